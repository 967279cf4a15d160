"""A pool of warm lanes that a Python caller keeps across campaigns.

Every ``synchro-controller --jobs N`` starts N lanes (a process, its simulation node,
DDS discovery: a few tenths of a second each when forked, seconds as fresh interpreters)
and ends them with the campaign; with runs of a few tenths of a second that start-up is a
large part of a short campaign. A :class:`LanePool` starts
its lanes once, all at once, and lends them to every campaign it runs::

    with LanePool(2, log_root="bags/logs/lanes") as pool:
        pool.up("a.yaml")                     # optional: start the lanes now
        pool.run_campaign("a.yaml", "bags")   # 0: done, 1: a run failed, 128+N: signal N
        pool.run_campaign("b.yaml", "bags")   # the same lanes and nodes, no start-up

Each lane keeps its node between runs and between campaigns and resets it before every
run, as a serial campaign does, so summaries and bags equal the serial campaign's bit for
bit (a campaign whose node must be started otherwise, another mode or rate, makes each
lane restart its node once). A lane that dies fails its run and is replaced for the next
one. The lanes' logs are in ``log_root/lane-<host>-<domain>/``. :meth:`LanePool.down`
(or leaving the ``with``) ends them; a lane also ends when its caller is gone (its
standard input closes) and its node when the lane is gone, so no process outlives the
caller. Ctrl-C during :meth:`~LanePool.run_campaign` ends the runs in progress as
``interrupted`` (the lanes they ran on end too; the next campaign starts new ones).
One campaign at a time per pool.
"""
from __future__ import annotations

import threading
from pathlib import Path
from typing import Any, Callable, Sequence

from .campaign import load_campaign
from .executors import LocalLanes
from .lane import Lane, LaneArgs, LaneDied
from .parallel import ParallelCampaign
from .resume import plan_resume
from .runner import CampaignRunner
from .stop_flag import StopFlag

__all__ = ["LanePool", "POOL_JOBS"]

#: Allowed pool sizes (inclusive), as ``--jobs``.
POOL_JOBS = (1, 64)


class LanePool:
    """``jobs`` warm lanes (see the module docstring).

    Parameters
    ----------
    jobs : int
        Lanes, 1..64.
    log_root : path
        Folder of the lanes' logs.
    namespace, sim_args, startup_timeout
        As ``synchro-controller``'s ``--namespace``, ``--sim-arg``, ``--startup-timeout``.
    """

    def __init__(self, jobs: int, *, log_root: str | Path, namespace: str = "synchro",
                 sim_args: Sequence[str] = (), startup_timeout: float = 60.0):
        if not POOL_JOBS[0] <= jobs <= POOL_JOBS[1]:
            raise ValueError(f"jobs = {jobs} is out of range [{POOL_JOBS[0]}, {POOL_JOBS[1]}]")
        self.log_root = Path(log_root).resolve()
        self.namespace = namespace
        self.sim_args = tuple(sim_args)
        self.startup_timeout = startup_timeout
        #: the lanes (None: not started, or lost); LocalLanes replaces lost ones in place
        self.lanes: list[Lane | None] = [None] * jobs
        self._busy = threading.Lock()

    def _args(self, campaign_file: str | Path, campaign_name: str, output: str | Path) -> LaneArgs:
        return LaneArgs(campaign_file=str(Path(campaign_file).resolve()), campaign_name=campaign_name,
                        output=str(Path(output).resolve()), namespace=self.namespace,
                        sim_args=self.sim_args, startup_timeout=self.startup_timeout)

    def up(self, campaign_file: str | Path) -> None:
        """Start the lanes not running, all at once, with nodes as ``campaign_file`` needs them;
        return when every node is up. CampaignError for a bad file, LaneDied for a lane
        that did not start (the others stay up)."""
        campaign = load_campaign(campaign_file)
        args = self._args(campaign_file, campaign.name, self.log_root)
        for i, lane in enumerate(self.lanes):
            if lane is not None and not lane.alive:
                lane.close(timeout=10.0)
                lane = None
            if lane is None:
                self.lanes[i] = Lane(args, log_root=self.log_root, wait=False)
        failed: list[str] = []
        for i, lane in enumerate(self.lanes):
            try:
                lane.wait_ready()
            except LaneDied as exc:
                self.lanes[i] = None
                failed.append(str(exc))
        if failed:
            raise LaneDied("; ".join(failed))

    def lane_pids(self) -> list[int | None]:
        """Process id of each lane (None where none runs): the same ids mean no lane start."""
        return [lane.pid if lane is not None and lane.alive else None for lane in self.lanes]

    def run_campaign(self, campaign_file: str | Path, output: str | Path, *, resume: bool = False,
                     progress: bool = False, log: Callable[[str], None] = print, stop=None) -> int:
        """Run a campaign on the pool's lanes, as ``synchro-controller --campaign FILE --jobs N``;
        its exit code. CampaignError for a bad file; FileExistsError for an existing output
        (without ``resume``). ``stop``: a StopFlag; without one, SIGINT/SIGTERM are caught
        while the campaign runs (in the main thread)."""
        campaign = load_campaign(campaign_file)
        prior: list[dict[str, Any]] = []
        todo = list(campaign.runs)
        if resume:
            prior, todo = plan_resume(campaign, output)
            log(f"resume: {len(prior)} run(s) complete, {len(todo)} to run")
            if not todo:
                return 0
        else:
            existing = CampaignRunner(campaign, output=output).existing_outputs()
            if existing:
                raise FileExistsError(f"refusing to overwrite existing output of campaign {campaign.name!r}: "
                                      + ", ".join(str(p) for p in existing))
        own = stop is None and threading.current_thread() is threading.main_thread()
        if own:
            stop = StopFlag().install()
        try:
            with self._busy:
                executor = LocalLanes(len(self.lanes), self._args(campaign_file, campaign.name, output), pool=self)
                return ParallelCampaign(campaign, executor, output=output, todo=todo, prior_rows=prior,
                                        progress=progress, log=log, stop=stop).run()
        finally:
            if own:
                stop.restore()

    def down(self) -> None:
        """End every lane (its node first)."""
        for i, lane in enumerate(self.lanes):
            if lane is not None:
                lane.close()
                self.lanes[i] = None

    def __enter__(self) -> "LanePool":
        return self

    def __exit__(self, *exc) -> None:
        self.down()
