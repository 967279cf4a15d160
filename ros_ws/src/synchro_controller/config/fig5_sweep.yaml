# Fig. 5's trend in the live loop: synchronization and engagement times against the
# maximum shift force F_s,max and the force rate dF_s/dt of the paper's schedule.
# Expect t_sync to fall as either grows (until the ramp no longer reaches F_s,max
# before synchronization, where more F_s,max stops helping).
#   synchro-controller --campaign ros_ws/src/synchro_controller/config/fig5_sweep.yaml
campaign: fig5_sweep
description: paper schedule, F_s,max x force rate grid
mode: lockstep
publish_rate: 1000.0
defaults:
  end: {stop_on: [engaged, clash], timeout: 1.0}
runs:
  - name: paper
    profile: {kind: paper}
    sweep:
      profile.max: [200.0, 300.0, 400.0, 600.0]
      profile.rate: [1000.0, 2000.0, 4000.0]
