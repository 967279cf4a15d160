"""Names vulture cannot see used: module hooks, entry points, ROS entities kept alive by
reference, dataclass fields that are public data, and signatures fixed by a base class.

Checked by ``scripts/test.sh`` (vulture, with the paths of pyproject.toml's [tool.vulture]).
"""
# ruff: noqa: F821, B018

# module hooks (lazy exports: PEP 562)
__getattr__
__dir__

# ROS entities held so they are not destroyed (a node's service, its timer, the open bag)
_srv_reset
_diag_timer
_bag
additional_constraints   # ParameterDescriptor field rclpy reads

# public data: fields of result objects read by callers and serialized whole
i_start
i_end
state_log_ns
cmd_log_ns
repetitions
already_complete
starting_time_ns
duration_ns
JOINT_OF_COORDINATE      # the contract's coordinate -> joint map (docs/interface.md)
terminal                 # benchmarks/bench_sim.py: a result attribute it reports

# signatures fixed by the overridden or faked API
indentless               # yaml.Emitter.increase_indent
event_callbacks          # tests: a fake of rclpy's Node.create_subscription
alive                    # tests/rosutil.py: NodeProcess.alive, for interactive debugging

# synchro_sim public API the model's users call (not referenced inside the repository)
contact_changes          # Stepper: chamfer contact openings and closings, a diagnostic count
tooth_phase_at_contact   # Stepper: the engaging-teeth phase when the teeth met, a diagnostic
gear_temperature_start   # shiftcycle.Shift: a column of the shift-cycle CSV
apply                    # Stepper.apply: one command for the current tick
STUDIES                  # synchro_sim.studies: the names of the paper's studies

# foxglove-sdk: the ServerListener callbacks the server calls, and rcl_interfaces ParameterValue fields
on_unsubscribe
on_get_parameters
on_set_parameters
on_parameters_subscribe
on_parameters_unsubscribe
on_connection_graph_subscribe
on_connection_graph_unsubscribe
request_id
double_value
integer_value
bool_value
string_value

# a flag of distributed that the exploration engine sets (synchro_sim/explore/engine.py)
_forkserver_preload_set
# fields of multiprocessing's forkserver that the exploration engine fills in for a forked one (same file)
_forkserver_address
_forkserver_alive_fd
