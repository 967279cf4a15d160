"""A lane: one process with its own simulation node on its own ROS domain, serving runs.

Parallel and distributed campaigns (``--jobs``, ``--scheduler``) run their runs on lanes.
A lane process (``python -m synchro_controller.lane``) opens a
:class:`~synchro_controller.runner.CampaignRunner` (which starts a simulation node), then
reads runs, one JSON line each (``{"run": name, "campaign": file, "output": dir}``; the
campaign and output default to the lane's own), on stdin and answers each with the run's
summary row, one JSON line on its stdout; everything else it prints goes to its stderr
(the lane log, by default ``<output>/logs/<campaign>/lane-<host>-<domain>/``, with the
node's log). It ends at the end of its stdin, or after the run in progress when it gets
SIGINT/SIGTERM (that run ends as ``interrupted``, its bag finished).

A lane is warm across campaigns: a run of another campaign file is served by the same
runner and node (:meth:`~synchro_controller.runner.CampaignRunner.retarget`) when that
campaign starts its node the same way (mode, publish and control rates); otherwise the
lane stops its node and starts one for the new campaign. A lane pool
(:class:`~synchro_controller.pool.LanePool`) keeps lanes up between campaigns.

:class:`Lane` is the parent's side: it reserves a domain on this host
(:mod:`.domains`), starts the lane process on it in its own session, and hands it runs
one at a time. A lane that exits (or is killed) raises :class:`LaneDied` for its run.
Lanes started together overlap their start-ups: :class:`Lane` with ``wait=False``
starts the process, :meth:`Lane.wait_ready` waits for its node. Where it is safe
(:func:`~synchro_controller.forked.can_fork`: no ROS and no other Python thread here
yet) the lane process is forked from ours once the simulator's kernels are loaded
(:func:`warm_kernels`), and the lane forks its node before it starts ROS itself, so
neither pays an interpreter start, the imports or numba's set-up; otherwise both are
started as ``python -m``.
Because a lane keeps its node from run to run, like a serial campaign, its runs are bit
for bit those of a serial campaign.

Start-up. A lane's node starts with ``owner_check_wait`` 0: the node's look for another
owner of its topics (1 s by default) guards a user's domain against a second node, but a
lane's domain is reserved with the lock every synchro process takes before it uses a
domain of 1..101 (lanes here, lanes on Dask workers, the test suite), held until the lane
and its node are gone, so no other synchro node can be there; and a foreign publisher of the states
would still fail every run, since the runner checks before each run that ``joint_states``
and ``internal`` have exactly one publisher. The node is started before the lane sets up
its own ROS side (a node started as ``python -m`` boots while the lane loads its replay
kernels), and the lane waits for the node's services and first state, never a fixed time. Discovery:
where the loopback-only profile of :mod:`synchro_msgs_py.discovery` applies (no transport
set up by the user), a lane and its node use that profile with quicker participant
announcements (:func:`lane_profile`): with Fast DDS's defaults (5 initial announcements
100 ms apart, then one every 3 s) a node whose first announcements were missed was
found only 3 s later, in about half of the lane starts measured here; the lane log says
where each start-up's time went.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import rclpy
from rclpy.signals import SignalHandlerOptions

from synchro_msgs_py.discovery import LOCALHOST_PROFILE, PROFILE_ENVS, default_to_localhost

from .campaign import CampaignError, load_campaign
from .domains import reserve_domain
from .forked import ForkedProcess, can_fork, note_ros_started
from .runner import CampaignRunner, RunFailed
from .sim_process import SIDE_DIR, warm_node_kernels
from .stop_flag import StopFlag
from .summary import to_json, warm_up_replay

__all__ = ["Lane", "LaneArgs", "LaneDied", "lane_environment", "lane_profile", "main", "process_gone"]

#: Tick period the kernels are warmed with before lanes are forked (any period loads the same).
WARM_PERIOD_NS = 1_000_000

#: Longest a closed lane keeps its domain reserved for its node to exit, s.
NODE_EXIT_WAIT = 10.0

#: Participant announcements of a lane's processes: at start every 0.1 s for 2 s, then every 0.5 s.
LANE_DISCOVERY = """
        <builtin>
          <discovery_config>
            <initialAnnouncements>
              <count>20</count>
              <period><sec>0</sec><nanosec>100000000</nanosec></period>
            </initialAnnouncements>
            <leaseAnnouncement><sec>0</sec><nanosec>500000000</nanosec></leaseAnnouncement>
          </discovery_config>
        </builtin>"""


def process_gone(pid: int) -> bool:
    """No process ``pid``, or only its zombie (it has exited)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except (OSError, IndexError):
        return True


def lane_profile() -> str:
    """The loopback-only Fast DDS profile with a lane's quicker announcements (module docstring)."""
    text = LOCALHOST_PROFILE.read_text()
    anchor = "<useBuiltinTransports>false</useBuiltinTransports>"
    if anchor not in text:
        raise RuntimeError(f"{LOCALHOST_PROFILE} has no {anchor}")
    return text.replace(anchor, anchor + LANE_DISCOVERY, 1)


def lane_environment(domain: int, log_dir: Path) -> dict[str, str]:
    """The environment of a lane on ``domain`` (and so of its node and controller commands)."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1")
    default_to_localhost(env)
    if env.get(PROFILE_ENVS[0]) == str(LOCALHOST_PROFILE):  # ours, not the user's
        profile = log_dir / "fastdds_lane.xml"
        profile.write_text(lane_profile())
        env[PROFILE_ENVS[0]] = str(profile)
    return env


class LaneDied(RuntimeError):
    """The lane process ended (or could not start) before answering a run."""


@dataclass(frozen=True)
class LaneArgs:
    """What a lane needs: the campaign file and output root (absolute: a worker's cwd differs)."""

    campaign_file: str
    campaign_name: str
    output: str
    namespace: str = "synchro"
    sim_args: tuple[str, ...] = ()
    startup_timeout: float = 60.0

    def node_key(self) -> tuple:
        """What a lane's node is started with, whatever the campaign (a lane with another
        key cannot serve these runs)."""
        return self.namespace, self.sim_args, self.startup_timeout

    def argv(self, log_dir: Path) -> list[str]:
        out = [sys.executable, "-m", "synchro_controller.lane", "--campaign", self.campaign_file,
               "--output", self.output, "--namespace", self.namespace,
               "--startup-timeout", repr(self.startup_timeout), "--log-dir", str(log_dir),
               "--reserved-domain"]
        return out + [f"--sim-arg={a}" for a in self.sim_args]


class Lane:
    """A started lane process (see the module docstring).

    ``log_root``: where its log folder ``lane-<host>-<domain>/`` goes (default
    ``<output>/logs/<campaign>/``). ``wait``: wait for its node now (else call
    :meth:`wait_ready`).
    """

    def __init__(self, args: LaneArgs, *, log_root: str | Path | None = None, wait: bool = True,
                 fork: bool = True):
        self.args = args
        self.lease = reserve_domain()
        self.domain = self.lease.id
        root = Path(log_root) if log_root is not None else Path(args.output) / "logs" / args.campaign_name
        self.log_dir = root / f"lane-{platform.node()}-{self.domain}"
        self.log_dir.mkdir(parents=True, exist_ok=True)
        env = lane_environment(self.domain, self.log_dir)
        argv = args.argv(self.log_dir)
        self.forked = fork and can_fork()
        if self.forked:
            warm_kernels()  # once per process: the lane and its node are forked with them loaded
        with open(self.log_dir / "lane.log", "ab") as log:
            # the lane holds the domain's lock too: if we are killed while it still runs,
            # no other lane on this machine can take its domain
            if self.forked:  # the lane's main in a copy of this process (no interpreter start)
                self.proc = ForkedProcess(_forked_main, ["synchro_controller.lane", *argv[3:]], env=env,
                                          stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=log.fileno(),
                                          keep_fds=(self.lease.fileno(),))
            else:
                self.proc = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                             stderr=log, env=env, text=True, start_new_session=True,
                                             pass_fds=(self.lease.fileno(),))
        self.ready = False
        if wait:
            self.wait_ready()

    def wait_ready(self) -> None:
        """Wait until the lane's node is up; LaneDied (the lane closed) if it does not start."""
        if self.ready:
            return
        try:
            hello = self._read()
        except LaneDied:
            self.close(timeout=10.0)
            raise
        if not hello.get("ready"):
            self.close()
            raise LaneDied(f"the lane on ROS domain {self.domain} did not start: "
                           f"{hello.get('error', 'stopped')}; see {self.log_dir / 'lane.log'}")
        self.ready = True

    def _read(self) -> dict[str, Any]:
        line = self.proc.stdout.readline()
        if not line:
            code = self.proc.wait()
            raise LaneDied(f"the lane process on ROS domain {self.domain} exited (code {code}); "
                           f"see {self.log_dir / 'lane.log'}")
        return json.loads(line)

    @property
    def alive(self) -> bool:
        return self.proc.poll() is None

    @property
    def pid(self) -> int:
        return self.proc.pid

    def run(self, name: str, campaign_file: str | None = None, output: str | None = None) -> dict[str, Any]:
        """Carry out run ``name`` (of ``campaign_file`` into ``output``; default: the lane's
        own); its summary row. LaneDied if the lane ends first."""
        self.wait_ready()
        req = {"run": name, "campaign": campaign_file or self.args.campaign_file,
               "output": output or self.args.output}
        try:
            self.proc.stdin.write(json.dumps(req) + "\n")
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError):
            raise LaneDied(f"the lane process on ROS domain {self.domain} is gone "
                           f"(code {self.proc.poll()})") from None
        msg = self._read()
        if "row" not in msg:
            raise LaneDied(f"the lane could not run {name!r}: {msg.get('error')}")
        return msg["row"]

    def interrupt(self) -> None:
        """End the run in progress as interrupted (its bag is finished), then the lane."""
        if self.alive:
            self.proc.send_signal(signal.SIGINT)

    def close(self, timeout: float = 60.0) -> None:
        """End of input: the lane stops its node and exits (killed after ``timeout`` s)."""
        try:
            self.proc.stdin.close()
        except OSError:
            pass
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.proc.stdout.close()
        self._wait_for_node_exit()
        self.lease.release()

    def _wait_for_node_exit(self) -> None:
        """The node of a killed lane exits by itself (it watches its parent): keep the domain
        reserved until it has, so the next lane on it meets no node but its own."""
        try:
            pid = int((self.log_dir / SIDE_DIR / "simulation_node.pid").read_text().split()[1])
        except (OSError, ValueError, IndexError):
            return  # it never started
        deadline = time.monotonic() + NODE_EXIT_WAIT
        while not process_gone(pid) and time.monotonic() < deadline:
            time.sleep(0.05)


def warm_kernels() -> None:
    """Load the compiled kernels of a lockstep lane's node and replay (numba's set-up and
    the cached kernels; about 1 s of CPU the first time in a process, nothing after).
    (Each lane looks up its bags' provenance itself, while its node starts.)"""
    warm_node_kernels(WARM_PERIOD_NS)
    warm_up_replay(WARM_PERIOD_NS)


def _forked_main(argv: list[str]) -> int:
    return main(argv[1:])


def main(argv: Sequence[str] | None = None) -> int:
    """The lane process (see the module docstring)."""
    ap = argparse.ArgumentParser(prog="synchro_controller.lane")
    ap.add_argument("--campaign", required=True)
    ap.add_argument("--output", required=True)
    ap.add_argument("--namespace", default="synchro")
    ap.add_argument("--sim-arg", action="append", default=[])
    ap.add_argument("--startup-timeout", type=float, default=60.0)
    ap.add_argument("--log-dir", required=True)
    ap.add_argument("--reserved-domain", action="store_true",
                    help="ROS_DOMAIN_ID is reserved for this lane: skip the node's owner check")
    args = ap.parse_args(argv)
    # the protocol owns our stdout; anything else printed (rclpy, the runner) goes to stderr
    proto = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)

    def send(msg: dict[str, Any]) -> None:
        proto.write(to_json(msg) + "\n")
        proto.flush()

    stop = StopFlag()
    for s in (signal.SIGINT, signal.SIGTERM):  # no escalation: the parent asks once, then waits
        signal.signal(s, lambda signum, _f: stop.set(signum))
    log = lambda text: print(text, file=sys.stderr, flush=True)  # noqa: E731

    def new_runner(campaign, output) -> CampaignRunner:
        return CampaignRunner(campaign, output=output, namespace=args.namespace, progress=False,
                              stop=stop, sim_args=args.sim_arg, startup_timeout=args.startup_timeout,
                              log=log, sim_log_dir=args.log_dir,
                              owner_check_wait=0.0 if args.reserved_domain else None, fork_node=True)

    try:
        campaign = load_campaign(args.campaign)
    except CampaignError as exc:
        send({"ready": False, "error": str(exc)})
        return 2
    runner = new_runner(campaign, args.output)
    runner.start_node()  # forked from here while that is safe: before ROS starts here
    # one rclpy context for the lane's life: runners of later campaigns reuse it
    default_to_localhost()
    note_ros_started()
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    current = (str(Path(args.campaign).resolve()), str(Path(args.output).resolve()))
    try:
        if not runner.open():
            send({"ready": False, "error": "stopped"})
            return 128 + (stop.signum or signal.SIGINT)
        send({"ready": True, "domain": os.environ.get("ROS_DOMAIN_ID", "0"), "pid": os.getpid()})
        for line in sys.stdin:
            req = json.loads(line)
            name = req["run"]
            want = (str(Path(req.get("campaign") or current[0]).resolve()),
                    str(Path(req.get("output") or current[1]).resolve()))
            if want != current:
                try:
                    other = load_campaign(want[0])
                except CampaignError as exc:
                    send({"run": name, "error": str(exc)})
                    continue
                if not runner.retarget(other, want[1]):
                    log(f"campaign {other.name} starts its node otherwise: restarting the node")
                    runner.shutdown()
                    runner = new_runner(other, want[1])
                    if not runner.open():
                        return 128 + (stop.signum or signal.SIGINT)
                campaign, current = other, want
                log(f"serving campaign {campaign.name} into {want[1]}")
            spec = next((r for r in campaign.runs if r.name == name), None)
            if spec is None:
                send({"run": name, "error": f"campaign {campaign.name!r} has no run {name!r}"})
                continue
            send({"run": name, "row": runner.run_spec(spec)})
            if stop.is_set() or runner.sim_dead:
                break
    except (RunFailed, CampaignError) as exc:
        send({"ready": False, "error": str(exc)})
        return 1
    finally:
        runner.shutdown(end_ros=True)  # our ROS side ends while the node's does
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
