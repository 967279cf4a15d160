# The paper's schedule against the node paced by the wall clock (1 kHz).
campaign: realtime_baseline
description: paper schedule in realtime
mode: realtime
publish_rate: 1000.0
runs:
  - name: baseline
    profile: paper
    end: {stop_on: [engaged, clash], timeout: 1.0}
