#!/usr/bin/env bash
# The main job end to end:
#   1. the paper's baseline downshift offline (phase table, t_sync, performance diagram),
#   2. the same run live: the simulation node in lockstep, driven by the controller node,
#      recorded as a rosbag2 MCAP bag,
#   3. the analysis of the bag (metrics table, CSV/JSON), its re-simulation check,
#      the performance diagram from the bag and the HTML campaign report,
#   4. a quick design exploration on Dask: Sobol indices of t_sync and the peak shift
#      force for cone friction and cone angle, with their bar plot.
#   5. your own controller in the loop: examples/my_controller.py (30 lines of plain rclpy)
#      drives a lockstep node live, recorded by `synchro-bag record`, then analysed.
# Usage: bash scripts/demo.sh [CAMPAIGN.yaml]   (default: the paper baseline)
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bash scripts/setup.sh
bin="$root/.venv/bin"
# keep discovery on this host unless the caller opened it up
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
campaign="${1:-ros_ws/src/synchro_controller/config/paper_baseline.yaml}"
stamp="$(date +%Y%m%d-%H%M%S)"
out="out/demo-$stamp"
bags="bags/demo-$stamp"
mkdir -p "$out"

echo "== 1. offline: the paper's baseline downshift (synchro_sim)"
"$bin/synchro-sim" run --profile paper --json "$out/offline.json" --csv "$out/offline.csv" \
  --plot "$out/offline_performance_diagram.png"

echo
echo "== 2. live: simulation node + controller node, recorded to $bags"
"$bin/synchro-controller" --campaign "$campaign" --output "$bags"

camp_dir="$(find "$bags" -mindepth 1 -maxdepth 1 -type d | head -n 1)"
echo
echo "== 3. analysis of the recorded bags in $camp_dir"
"$bin/synchro-bag" analyze "$camp_dir" --json "$out/analysis.json" --csv "$out/analysis.csv"
echo
"$bin/synchro-bag" replay "$camp_dir"
for run in "$camp_dir"/*/; do
  [ -f "$run/metadata.yaml" ] || continue
  name="$(basename "$run")"
  "$bin/synchro-bag" plot "$run" -o "$out/${name}_performance_diagram.png"
done
"$bin/synchro-bag" report "$camp_dir" -o "$out/report.html"

echo
echo "== 4. design exploration: Sobol sensitivity of t_sync and peak force (Dask LocalCluster)"
"$bin/synchro-sim" explore sobol --vary mu_cone=0.12:0.22 --vary cone_angle=0.105:0.14 --samples 64 \
  --outputs t_sync,peak_force --out "$out/sobol"

echo
echo "== 5. your own controller: examples/my_controller.py, recorded by synchro-bag record"
own="$bags/my_controller"
node_log="$out/my_controller_node.log"
rec_log="$out/my_controller_record.log"
"$bin/python" -m synchro_sim_node --ros-args -r __ns:=/synchro -p mode:=lockstep >"$node_log" 2>&1 &
node_pid=$!
rec_pid=""
cleanup() {
  [ -n "$rec_pid" ] && kill -INT "$rec_pid" 2>/dev/null || true
  kill -INT "$node_pid" 2>/dev/null || true
}
trap cleanup EXIT
# wait for the node (its start line), then for the recorder (its "recording into" line)
for _ in $(seq 600); do grep -q "mode lockstep" "$node_log" && break; sleep 0.1; done
"$bin/synchro-bag" record -o "$own" >"$rec_log" 2>&1 &
rec_pid=$!
for _ in $(seq 600); do grep -q "recording into" "$rec_log" && break; sleep 0.1; done
"$bin/python" examples/my_controller.py 300 30 2   # 2: the node and the recorder hear it
kill -INT "$rec_pid"; wait "$rec_pid" || true; rec_pid=""
kill -INT "$node_pid"; wait "$node_pid" || true
trap - EXIT
"$bin/synchro-bag" info "$own"
"$bin/synchro-bag" analyze "$own" --csv "$out/my_controller.csv"

echo
echo "== results"
echo "offline run:         $out/offline.json, $out/offline.csv, $out/offline_performance_diagram.png"
echo "bags:                $camp_dir/<run>/ (metadata.yaml + .mcap; open with any rosbag2/MCAP tool)"
echo "analysis:            $out/analysis.csv, $out/analysis.json"
echo "diagrams from bags:  $out/*_performance_diagram.png"
echo "campaign report:     $out/report.html (self-contained, open in a browser)"
echo "exploration:         $out/sobol/sobol.csv, $out/sobol/result.json, $out/sobol/sobol.png"
echo "your controller:     $own/ (synchro-bag record), metrics in $out/my_controller.csv"
