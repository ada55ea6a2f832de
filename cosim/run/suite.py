"""``cosim suite``: every scenario of a folder run as its own run folder, one verdict each.

Scenarios run one after another, or on ``workers`` processes side by side. Each scenario is a
run of its own (its own launcher, router and ports: :mod:`runtime.launcher` binds port 0), and
a lockstep run is a function of its scenario and seed, so the verdicts and episode results do
not depend on how many run at once; the JUnit file lists the cases in file order either way.
A lockstep graph mostly waits on one process at a time, so two runs on two cores take less
wall time than one after the other.

A worker runs its scenario in its main thread, where the launcher turns SIGINT/SIGTERM into a
clean shutdown of its children. The suite process passes a SIGTERM of its own on to every
worker (Ctrl-C reaches them through the terminal's process group) and waits for them, so no
node process outlives the suite.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import signal
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path

from bridge.zenoh_config_file import ZenohConfigError
from cosim.run import command as run_cmd
from cosim.run.graph import InProcessUnsupported
from cosim.run.progress import EpisodeProgress
from cosim.run.report import SuiteCase
from cosim.scenario import Scenario, load_scenario
from runtime.launcher import LaunchError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SuiteOptions:
    """How every scenario of the suite is run (the ``cosim suite`` options)."""

    out_root: Path
    episodes: int | None = None
    record_images: str | None = None
    in_process: bool = False
    record: bool = True
    zenoh_config: Path | None = None
    node_zenoh_config: Path | None = None


@dataclass
class CaseOutcome:
    """A finished scenario: its verdict and each episode's success, in episode order."""

    case: SuiteCase
    successes: list[bool]


def run_case(
    file: Path, sc: Scenario, options: SuiteOptions, progress: EpisodeProgress | None = None
) -> CaseOutcome:
    """Runs one scenario into ``options.out_root / sc.name``; bad input becomes an error case."""
    t0 = time.perf_counter()
    try:
        report = run_cmd.run_scenario(
            sc,
            policy=None,
            out_dir=options.out_root / sc.name,
            in_process=options.in_process,
            record=options.record,
            progress=progress,
            zenoh_config=options.zenoh_config,
            node_zenoh_config=options.node_zenoh_config,
        )
    except (run_cmd.RunDirBusy, ZenohConfigError, LaunchError, InProcessUnsupported) as err:
        return CaseOutcome(SuiteCase(name=sc.name, passed=False, error=str(err), file=str(file)), [])
    case = SuiteCase.from_report(report, file=str(file))
    case.time_s = time.perf_counter() - t0
    return CaseOutcome(case, [bool(e.success) for e in report.episodes])


def _run_case_in_worker(file: Path, options: SuiteOptions) -> CaseOutcome:
    """A worker's task: the scenario is read again here (the parent has already validated it)."""
    sc = load_scenario(file).with_overrides(episodes=options.episodes, record_images=options.record_images)
    return run_case(file, sc, options)


def _worker_init(log_level: int) -> None:
    logging.basicConfig(level=log_level, format="%(levelname)s %(name)s: %(message)s")


def run_suite(
    loaded: list[tuple[Path, Scenario]],
    options: SuiteOptions,
    *,
    workers: int = 1,
    progress: EpisodeProgress,
    on_case: Callable[[SuiteCase], None],
) -> list[SuiteCase]:
    """Runs every ``(file, scenario)``; ``on_case`` is told of each case as it finishes.

    Returns the cases in the order of ``loaded``, however many ran at once."""
    if workers < 1:
        raise ValueError(f"cosim suite: --workers must be >= 1, got {workers}")
    if workers == 1 or len(loaded) <= 1:
        return _run_one_after_another(loaded, options, progress, on_case)
    return _run_side_by_side(loaded, options, min(workers, len(loaded)), progress, on_case)


def _run_one_after_another(
    loaded: list[tuple[Path, Scenario]],
    options: SuiteOptions,
    progress: EpisodeProgress,
    on_case: Callable[[SuiteCase], None],
) -> list[SuiteCase]:
    cases = []
    for file, sc in loaded:
        progress.set_description(sc.name)
        progress.start_source()
        outcome = run_case(file, sc, options, progress)
        cases.append(outcome.case)
        on_case(outcome.case)
    return cases


def _run_side_by_side(
    loaded: list[tuple[Path, Scenario]],
    options: SuiteOptions,
    workers: int,
    progress: EpisodeProgress,
    on_case: Callable[[SuiteCase], None],
) -> list[SuiteCase]:
    progress.set_description(f"{workers} at once")
    results: dict[int, SuiteCase] = {}
    previous = signal.getsignal(signal.SIGTERM)
    signal.signal(signal.SIGTERM, _raise_system_exit)
    pool = ProcessPoolExecutor(
        workers,
        mp_context=mp.get_context("spawn"),
        initializer=_worker_init,
        initargs=(logging.getLogger().getEffectiveLevel(),),
    )
    try:
        pending: dict[Future, int] = {
            pool.submit(_run_case_in_worker, file, options): i for i, (file, _sc) in enumerate(loaded)
        }
        while pending:
            done, _ = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
            progress.tick()
            for fut in done:
                i = pending.pop(fut)
                outcome = fut.result()
                for success in outcome.successes:
                    progress.episode_finished(success)
                results[i] = outcome.case
                on_case(outcome.case)
    except BaseException:
        # SIGTERM or Ctrl-C here, or a worker that died: every worker's launcher shuts its own
        # children down on SIGTERM; wait for them so nothing outlives the suite.
        for child in mp.active_children():
            child.terminate()
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    finally:
        signal.signal(signal.SIGTERM, previous)
    pool.shutdown(wait=True)
    return [results[i] for i in range(len(loaded))]


def _raise_system_exit(signum: int, _frame) -> None:
    raise SystemExit(128 + signum)
