# The paper's shift-force schedule (section 3.2) at the paper's parameters
# (synchro_sim defaults: Table 2, 1000 rpm sleeve, 700 rpm gear), in lockstep.
#   synchro-controller --campaign ros_ws/src/synchro_controller/config/paper_baseline.yaml
campaign: paper_baseline
description: the paper's schedule, F_s,max 400 N at 2000 N/s, default parameters
mode: lockstep
publish_rate: 1000.0
runs:
  - name: baseline
    profile: paper
    end: {stop_on: [engaged, clash], timeout: 1.0}
