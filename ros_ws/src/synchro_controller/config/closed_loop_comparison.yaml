# Open-loop paper schedule against three closed-loop laws that react to the
# published state (synchro_controller.laws), at the paper's parameters and with a
# slipperier, hotter cone (mu_cone 0.12).
#   synchro-controller --campaign ros_ws/src/synchro_controller/config/closed_loop_comparison.yaml
campaign: closed_loop_comparison
description: paper schedule vs slip-scheduled force, chamfer-force limit, sleeve-speed PI
mode: lockstep
publish_rate: 1000.0
defaults:
  end: {stop_on: [engaged, clash], timeout: 1.0}
runs:
  - name: paper
    profile: paper
    sweep: {parameters.mu_cone: [0.17, 0.12]}
  - name: slip_scheduled       # full force at high slip, easing off as the speeds meet
    profile: {kind: slip_scheduled, rate: 4000.0, max: 500.0, min: 150.0, slip_ref: 10.0, after: 300.0}
    sweep: {parameters.mu_cone: [0.17, 0.12]}
  - name: chamfer_limit        # a stronger schedule, its chamfer force held to 300 N
    profile: {kind: chamfer_limit, limit: 300.0, recover_rate: 2000.0,
              base: {kind: paper, max: 600.0, rate: 4000.0}}
    sweep: {parameters.mu_cone: [0.17, 0.12]}
  - name: sleeve_pi            # paper schedule, then PI on the sleeve travel speed to engagement
    profile: {kind: sleeve_pi, v_ref: 0.3, kp: 2000.0, ki: 200000.0, min: 0.0, max: 800.0,
              base: paper}
    sweep: {parameters.mu_cone: [0.17, 0.12]}
