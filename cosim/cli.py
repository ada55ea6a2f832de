"""``cosim``: the one entry point (subcommands fixed by docs/architecture.md).

Exit status: 0 when a scenario's pass criteria hold (or a command succeeded), 1 when they
do not, 2 on bad input, with a message that names the file, the field and what was expected.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
import time
from pathlib import Path

from bridge.malloc import tune_malloc
from cosim.bench import WHATS as BENCH_WHATS
from cosim.bench.soak import add_arguments as add_soak_arguments

log = logging.getLogger("cosim")


def _setup_logging(verbose: bool) -> None:
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.INFO,
        format="%(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )


def cmd_run(args: argparse.Namespace) -> int:
    from cosim.run import command as run_cmd
    from cosim.run.progress import EpisodeProgress, progress_wanted
    from cosim.scenario import ScenarioError, load_scenario

    try:
        sc = load_scenario(args.scenario).with_overrides(
            policy=args.policy, episodes=args.episodes, seed=args.seed, record_images=args.record_images
        )
        if args.policy:
            from policies.registry import list_policies

            if args.policy not in list_policies():
                raise ScenarioError(
                    "--policy",
                    None,
                    "policy",
                    f"expected one of {', '.join(list_policies())}, got {args.policy!r}",
                )
    except ScenarioError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    err_text = _policy_preflight(sc)
    if err_text:
        print(f"error: {err_text}", file=sys.stderr)
        return 2
    if args.in_process:
        from cosim.run.graph import in_process_problem

        problem = in_process_problem(sc)
        if problem is not None:
            print(f"error: --in-process: {problem}", file=sys.stderr)
            return 2
    if args.base == "can":
        from cosim.sim.virtual_base import unsupported_faults

        bad = unsupported_faults(sc.faults)
        if bad:
            print(f"error: {sc.source or sc.name}: --base can: {'; '.join(bad)}", file=sys.stderr)
            return 2
    zenoh_err = _zenoh_files_preflight(args)
    if zenoh_err:
        print(f"error: {zenoh_err}", file=sys.stderr)
        return 2
    if args.live is not None:
        if args.in_process:
            print(
                "error: --live needs the multi-process run (the recorder serves it), not --in-process",
                file=sys.stderr,
            )
            return 2
        from bridge.live import import_foxglove

        try:
            import_foxglove()
        except RuntimeError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        taken = _port_taken(args.live) if args.live != LIVE_AUTO else None
        if taken:
            print(f"error: --live {args.live}: {taken}; another port, or --live alone", file=sys.stderr)
            return 2
    from bridge.zenoh_config_file import ZenohConfigError
    from runtime.launcher import LaunchError

    out = Path(args.out) if args.out else run_cmd.new_run_dir(Path("runs"), sc.name)
    live_port = None if args.live is None else (DEFAULT_LIVE_PORT if args.live == LIVE_AUTO else args.live)
    try:
        with EpisodeProgress(
            sc.episodes, enabled=progress_wanted(sys.stderr, args.json), stream=sys.stderr, desc=sc.name
        ) as progress:
            report = run_cmd.run_scenario(
                sc,
                policy=args.policy,
                out_dir=out,
                in_process=args.in_process,
                record=not args.no_record,
                echo_logs=args.verbose,
                live_port=live_port,
                live_any_port=args.live == LIVE_AUTO,
                progress=progress,
                base=args.base,
                zenoh_config=_path_or_none(args.zenoh_config),
                node_zenoh_config=_path_or_none(args.node_zenoh_config),
            )
    except (run_cmd.RunDirBusy, ZenohConfigError, LaunchError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except run_cmd.RunInterrupted as stop:
        done = sum(1 for e in stop.report.episodes if e.failure != "interrupted")
        print(
            f"interrupted after {done} of {len(stop.report.episodes)} episode(s); "
            f"report of the finished ones: {stop.out_dir / 'report.md'}",
            file=sys.stderr,
        )
        return 130
    d = report.to_dict()
    print(
        f"{sc.name} [base {args.base}]: {'PASS' if d['passed'] else 'FAIL'}  success {d['success_rate']:.0%} "
        f"({sum(e['success'] for e in d['episodes'])}/{len(d['episodes'])})  wall {d['wall_time_s']:.1f} s  "
        f"RTF {d['realtime_factor'] or 0:.2f}  -> {out}/report.md"
    )
    if args.json:
        print(report.to_json())
    return 0 if d["passed"] else 1


def cmd_suite(args: argparse.Namespace) -> int:
    from cosim.run import command as run_cmd
    from cosim.run.progress import EpisodeProgress, progress_wanted
    from cosim.run.report import SuiteCase, write_junit
    from cosim.run.suite import SuiteOptions, run_suite
    from cosim.scenario import ScenarioError, load_scenario

    if args.workers < 1:
        print(f"error: --workers must be >= 1, got {args.workers}", file=sys.stderr)
        return 2
    files = sorted(Path(args.dir).glob("*.yaml"))
    if not files:
        print(f"error: {args.dir}: no *.yaml scenario files", file=sys.stderr)
        return 2
    zenoh_err = _zenoh_files_preflight(args)
    if zenoh_err:
        print(f"error: {zenoh_err}", file=sys.stderr)
        return 2
    cases = []
    out_root = Path(args.out) if args.out else run_cmd.new_run_dir(Path("runs"), "suite")
    # Every file is parsed first, so the progress bar knows how many episodes the suite has.
    loaded = []
    for f in files:
        try:
            sc = load_scenario(f).with_overrides(episodes=args.episodes, record_images=args.record_images)
        except ScenarioError as err:
            cases.append(SuiteCase(name=f.stem, passed=False, error=str(err), file=str(f)))
            print(f"{f.stem}: ERROR {err}", file=sys.stderr)
            continue
        except Exception as err:  # a parser bug must cost one case, not the rest of the suite
            log.exception("reading %s failed", f)
            text = f"{f}: internal error while reading the scenario: {type(err).__name__}: {err}"
            cases.append(SuiteCase(name=f.stem, passed=False, error=text, file=str(f)))
            print(f"{f.stem}: ERROR {text}", file=sys.stderr)
            continue
        err_text = _policy_preflight(sc)
        if err_text:
            cases.append(SuiteCase(name=f.stem, passed=False, error=err_text, file=str(f)))
            print(f"{f.stem}: ERROR {err_text}", file=sys.stderr)
            continue
        loaded.append((f, sc))
    total = sum(sc.episodes for _, sc in loaded)
    options = SuiteOptions(
        out_root=out_root,
        episodes=args.episodes,
        record_images=args.record_images,
        in_process=args.in_process,
        record=not args.no_record,
        zenoh_config=_path_or_none(args.zenoh_config),
        node_zenoh_config=_path_or_none(args.node_zenoh_config),
    )
    with EpisodeProgress(total, enabled=progress_wanted(sys.stderr, False), stream=sys.stderr) as progress:

        def report_case(case: SuiteCase) -> None:
            if case.error:
                progress.echo(f"{case.name}: ERROR {case.error}")
            else:
                verdict = "PASS" if case.passed else "FAIL"
                progress.echo(f"{case.name}: {verdict} ({case.time_s:.0f} s) {'; '.join(case.reasons)}")

        finished: list[SuiteCase] = []

        def on_case(case: SuiteCase) -> None:
            finished.append(case)
            report_case(case)

        try:
            cases += run_suite(loaded, options, workers=args.workers, progress=progress, on_case=on_case)
        except KeyboardInterrupt:
            # Each scenario's run folder holds the report of its finished episodes; the JUnit file
            # says which scenarios finished and which were cut off.
            names = {c.name for c in finished}
            cut = [
                SuiteCase(name=sc.name, passed=False, error="interrupted (Ctrl-C)", file=str(f))
                for f, sc in loaded
                if sc.name not in names
            ]
            if args.junit:
                write_junit(args.junit, [*cases, *finished, *cut])
            print(f"interrupted: {len(finished)} of {len(loaded)} scenario(s) finished", file=sys.stderr)
            return 130
    if args.junit:
        write_junit(args.junit, cases)
    bad_input = any(c.error for c in cases)
    return 2 if bad_input else (0 if all(c.passed for c in cases) else 1)


LIVE_AUTO = -1  # --live without a PORT: 8765, or any free port when another run holds it
DEFAULT_LIVE_PORT = 8765


def _port_taken(port: int) -> str | None:
    """Why the live view could not listen on 127.0.0.1:``port`` (found before the run), or None."""
    import socket

    if not 0 < port < 65536:
        return f"{port} is not a TCP port"
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError as err:
            return f"127.0.0.1:{port} is taken ({err.strerror})"
    return None


def _path_or_none(value: str | None) -> Path | None:
    return Path(value) if value else None


def _zenoh_files_preflight(args: argparse.Namespace) -> str | None:
    """What is wrong with --zenoh-config / --node-zenoh-config, before any process is spawned."""
    from bridge.zenoh_config_file import ZenohConfigError, load_zenoh_overlay

    if (args.zenoh_config or args.node_zenoh_config) and args.in_process:
        return "--zenoh-config and --node-zenoh-config need the multi-process run, not --in-process"
    try:
        if args.zenoh_config:
            load_zenoh_overlay(args.zenoh_config)
    except ZenohConfigError as err:
        return f"--zenoh-config {err}"
    if args.node_zenoh_config and not Path(args.node_zenoh_config).exists():
        return f"--node-zenoh-config {args.node_zenoh_config}: no such file or folder"
    return None  # each node's file is checked by the Launcher, which knows the node names


def _policy_preflight(sc) -> str | None:
    """What would stop the scenario's policy from starting (its arguments, a learned policy's
    checkpoint), found before any process is spawned; None when it can start."""
    from cosim.scenario import KNOWN_POLICIES
    from policies.registry import get_policy_spec

    if sc.policy not in KNOWN_POLICIES:
        return None
    try:
        get_policy_spec(sc.policy).check(sc.policy_args)
    except ValueError as err:  # CheckpointError is one
        where = f"{sc.source}: " if sc.source else ""
        return f"{where}policy_args: {err}"
    return None


def cmd_scenario_validate(args: argparse.Namespace) -> int:
    from cosim.scenario import ScenarioError, load_scenario

    try:
        sc = load_scenario(args.file)
    except ScenarioError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except Exception as err:  # never a traceback for bad input, even through a parser bug
        log.debug("reading %s failed", args.file, exc_info=True)
        print(
            f"error: {args.file}: internal error while reading: {type(err).__name__}: {err}", file=sys.stderr
        )
        return 2
    err_text = _policy_preflight(sc)
    if err_text:
        print(f"error: {err_text}", file=sys.stderr)
        return 2
    print(f"{args.file}: ok ({sc.name}, {sc.episodes} episodes, {len(sc.faults)} faults)")
    return 0


def cmd_scenario_reference(args: argparse.Namespace) -> int:
    from cosim.scenario import format_document

    sys.stdout.write(format_document())
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    if args.what in ("soak", "chaos"):
        from cosim.bench import soak as bench_soak

        try:
            result = bench_soak.bench_output(args.what, args, bench_soak.run(args.what, args))
        except ValueError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        print(json.dumps(result) if args.json else json.dumps(result, indent=2))
        return 0 if result["passed"] else 1
    from cosim.bench import run_bench

    result = run_bench(args.what, quick=args.quick)
    if args.json:
        print(json.dumps(result))
    else:
        print(json.dumps(result, indent=2))
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from mcap.exceptions import McapError

    from bridge.transport import NoRouterError
    from bridge.zenoh_config_file import ZenohConfigError
    from runtime.replay import replay

    if not (math.isfinite(args.speed) and args.speed > 0):
        print(f"error: --speed: expected a finite factor > 0, got {args.speed}", file=sys.stderr)
        return 2
    try:
        n = replay(
            args.file,
            keys=args.keys,
            connect=args.connect,
            speed=args.speed,
            prefix=args.prefix,
            as_recorded=args.as_recorded,
            retime=args.retime,
            zenoh_config_file=args.zenoh_config,
        )
    except (FileNotFoundError, ZenohConfigError, NoRouterError, McapError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if n == 0:
        on = f" on {', '.join(args.keys)}" if args.keys else ""
        print(f"error: {args.file}: no messages{on}: nothing replayed", file=sys.stderr)
        return 2
    print(f"replayed {n} messages from {args.file}")
    return 0


def _robot_launch_ok(path: str) -> str | None:
    """Why the launch description cannot be used, or None."""
    from runtime.launcher import LaunchError, load_launch

    if not Path(path).is_file():
        return f"{path}: no such launch file"
    try:
        load_launch(path)
    except (LaunchError, TypeError, ValueError) as err:
        return f"{path}: {err}"
    except Exception as err:  # YAML syntax and the like
        return f"{path}: cannot read the launch description: {type(err).__name__}: {err}"
    return None


def _dock_robot_server(endpoint: str, namespace: str):
    """Nav2's DockRobot action for the stack ``robot up`` runs; returns what stops it."""
    from bridge.transport import open_client
    from policies.control.docking_action import DockingActionServer

    session = open_client([endpoint], "robot up: DockRobot server")
    server = DockingActionServer(session, namespace)
    print(f"DockRobot action server: /{namespace}/dock_robot", flush=True)

    def stop() -> None:
        server.close()
        session.close()

    return stop


CALIBRATION_TOPICS = {
    "camera/color/image_raw": "sensor_msgs/msg/Image",
    "camera/aligned_depth_to_color/image_raw": "sensor_msgs/msg/Image",
    "camera/color/camera_info": "sensor_msgs/msg/CameraInfo",
    "livox/lidar": "sensor_msgs/msg/PointCloud2",
}


def _robot_calibrate(args: argparse.Namespace, connect: list[str]) -> int:
    """``cosim robot calibrate``: the dock as the camera and as the LiDAR see it (policies.calibration)."""
    import numpy as np

    from bridge import messages as msgs
    from bridge.transport import NoRouterError
    from policies.calibration import camera_lidar_agreement
    from robots.scout_mini import T_base_camera, lidar_mount_xyz
    from runtime import robot as robot_cmd
    from runtime.launcher import LaunchError, load_launch

    if not (args.timeout > 0 and args.bearing_tol > 0 and args.range_tol > 0):
        print("error: --timeout, --bearing-tol and --range-tol: expected numbers > 0", file=sys.stderr)
        return 2
    try:
        specs = load_launch(args.launch)
        robot_cmd.apply_camera_topics(specs, args.camera_topics)
        wire = robot_cmd.wire_names(specs)
        got = robot_cmd.latest_messages(
            connect, CALIBRATION_TOPICS, args.timeout, args.namespace, args.prefix, wire
        )
    except (LaunchError, NoRouterError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    missing = [f"/{args.namespace}/{n}" for n in CALIBRATION_TOPICS if n not in got]
    if missing:
        print(f"calibrate: FAIL: nothing within {args.timeout:g} s on {', '.join(missing)}")
        return 1
    depth = msgs.image_to_array(got["camera/aligned_depth_to_color/image_raw"])
    depth_m = depth.astype(np.float32) / 1000.0 if depth.dtype == np.uint16 else depth.astype(np.float32)
    K = np.asarray(got["camera/color/camera_info"].k, dtype=np.float64).reshape(3, 3)
    cloud = msgs.pointcloud_to_array(got["livox/lidar"])[:, :3].astype(np.float64) + lidar_mount_xyz()
    res = camera_lidar_agreement(
        msgs.image_to_array(got["camera/color/image_raw"]),
        depth_m,
        K,
        np.asarray(T_base_camera(), dtype=np.float64),
        cloud,
        bearing_tol_deg=args.bearing_tol,
        range_tol_m=args.range_tol,
    )
    verdict = {True: "OK", False: "FAIL", None: "FAIL (not judged)"}[res.ok]
    print(f"calibrate: {verdict}: {res.detail}")
    return 0 if res.ok else 1


def cmd_robot(args: argparse.Namespace) -> int:
    from runtime import robot as robot_cmd

    connect = args.connect or ([] if args.robot_command == "up" else [robot_cmd.DEFAULT_ROUTER])
    from bridge.zenoh_config_file import ZenohConfigError, overlay_from_arg

    try:
        overlay_from_arg(None, connect)  # nothing beyond loopback without TLS, unasked
    except ZenohConfigError as err:
        print(f"error: --connect: {err}", file=sys.stderr)
        return 2
    if args.robot_command in ("preflight", "up"):
        err = _robot_launch_ok(args.launch)
        if err:
            print(f"error: {err}", file=sys.stderr)
            return 2
    if args.robot_command == "preflight":
        if not args.timeout > 0:
            print(f"error: --timeout: expected seconds > 0, got {args.timeout}", file=sys.stderr)
            return 2
        rows, status = robot_cmd.preflight(
            args.launch, args.timeout, connect, args.namespace, args.prefix, camera_topics=args.camera_topics
        )
        robot_cmd.print_rows(rows)
        print("preflight: " + ("OK" if status == 0 else f"FAIL ({sum(not r.ok for r in rows)} checks)"))
        return status
    if args.robot_command == "up":
        from runtime.launcher import LaunchError, load_launch

        if args.prefix:
            print(
                f"error: --prefix: robot up starts its nodes on the plain keys ({args.namespace}/...); "
                "a bridge's key prefix applies to preflight, dock and record, which listen through it",
                file=sys.stderr,
            )
            return 2

        from policies.on_robot import robot_policy_params

        try:
            specs = load_launch(args.launch)
            robot_cmd.bench_base(specs, args.fake_base, args.can_log)
            policy_params = robot_policy_params(robot_cmd.policy_node(specs).params, args.policy, args.ckpt)
        except LaunchError as err:
            print(f"error: {args.launch}: {err}", file=sys.stderr)
            return 2
        except ValueError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        return robot_cmd.up(
            args.launch,
            connect,
            args.namespace,
            fake_base=args.fake_base,
            can_log=args.can_log,
            policy_params=policy_params,
            services=lambda endpoint: _dock_robot_server(endpoint, args.namespace),
            camera_topics=args.camera_topics,
        )
    from bridge.transport import NoRouterError

    if args.robot_command == "dock":
        if not args.timeout > 0 or not args.silence_s > 0:
            print("error: --timeout and --silence-s: expected seconds > 0", file=sys.stderr)
            return 2
        try:
            _, status = robot_cmd.dock(connect, args.timeout, args.silence_s, args.namespace, args.prefix)
        except NoRouterError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        return status
    if args.robot_command == "calibrate":
        return _robot_calibrate(args, connect)
    if args.robot_command == "undock":
        if not args.timeout > 0:
            print(f"error: --timeout: expected seconds > 0, got {args.timeout}", file=sys.stderr)
            return 2
        try:
            _, status = robot_cmd.undock(connect, args.timeout, args.namespace, args.prefix)
        except NoRouterError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        return status
    if args.duration is not None and not args.duration > 0:
        print(f"error: --duration: expected seconds > 0, got {args.duration}", file=sys.stderr)
        return 2
    try:
        robot_cmd.record(args.out, connect, args.duration, args.namespace, args.prefix)
    except NoRouterError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


def cmd_dataset(args: argparse.Namespace) -> int:
    from cosim.dataset.generate import generate, parse_id_range

    try:
        ids = None if args.ids is None else parse_id_range(args.ids, args.samples)
        summary = generate(
            ids=ids,
            out=Path(args.out),
            samples=args.samples,
            workers=args.workers,
            seed=args.seed,
            scenes=args.scenes,
            split=args.split,
            progress=not args.no_progress,
            ray_address=args.ray,
            expert=args.expert,
        )
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(json.dumps(summary, indent=2))
    return 0


def cmd_dataset_manifest(args: argparse.Namespace) -> int:
    from cosim.dataset.manifest import write_manifest

    try:
        m = write_manifest(Path(args.dir), Path(args.out), args.name, progress=not args.no_progress)
    except (FileNotFoundError, ValueError) as err:  # ShardError is a ValueError
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(
        f"{args.out}: {m['samples_present']}/{m['samples_expected']} samples, "
        f"{m['bytes_total'] / 1e9:.2f} GB, sha256 {m['content_sha256'][:16]}"
    )
    return 0


def cmd_dataset_labels(args: argparse.Namespace) -> int:
    from cosim.dataset.generate import parse_id_range
    from learning.labels import LabelError, export_labels

    try:
        info = json.loads((Path(args.dir) / "dataset.json").read_text()) if Path(args.dir).is_dir() else None
        if info is None:
            raise ValueError(f"{args.dir}: not a dataset folder")
        samples = int(info["samples"])
        ids = range(0, samples) if args.ids is None else parse_id_range(args.ids, samples)
        rep = export_labels(
            args.dir,
            args.out,
            ids,
            chunk=args.chunk,
            allow_missing=args.allow_missing,
            progress=not args.no_progress,
        )
    except (OSError, KeyError, LabelError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    for name in rep["skipped"]:
        print(f"skipped {name}")
    print(
        f"{args.out}: {len(rep['written'])} chunk(s) written, {len(rep['unchanged'])} unchanged, "
        f"{len(rep['skipped'])} skipped; labels sha256 {rep['content_sha256'][:16]}"
    )
    return 0


def cmd_dataset_render(args: argparse.Namespace) -> int:
    from cosim.dataset.render_cache import render_cache

    try:
        rep = render_cache(
            args.labels,
            args.out,
            input_size=args.input_size,
            depth_stride=args.depth_stride,
            full_res=args.full_res,
            workers=args.workers,
            progress=not args.no_progress,
            from_images=args.from_images,
        )
    except (OSError, ValueError) as err:  # CacheError, LabelError, RecipeError, ShardError
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(
        f"{args.out}: {len(rep['written'])} chunk(s) rendered ({rep['samples_rendered']} samples in "
        f"{rep['wall_s']:.0f} s, {rep['cpu_s_per_sample']} CPU s and {rep['bytes_per_sample']} bytes a "
        f"sample), {len(rep['unchanged'])} up to date; renderer {rep['renderer']}"
    )
    return 0


def cmd_tables(args: argparse.Namespace) -> int:
    from learning.tables import write_tables

    try:
        out = write_tables(args.eval_json, args.out)
    except (OSError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"wrote {out}")
    return 0


def cmd_compare_experts(args: argparse.Namespace) -> int:
    from cosim.dataset.compare_experts import compare_experts

    try:
        summary = compare_experts(
            args.plans,
            seed=args.seed,
            workers=args.workers,
            out=Path(args.out),
            progress=not args.no_progress,
        )
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(json.dumps({k: v for k, v in summary.items() if k != "worst"}, indent=2))
    return 0


def _episode_bar(json_mode: bool, desc: str):
    """A progress bar over episodes (a terminal only, never with --json); total set later."""
    from cosim.run.progress import EpisodeProgress, progress_wanted

    return EpisodeProgress(0, enabled=progress_wanted(sys.stderr, json_mode), stream=sys.stderr, desc=desc)


def _quiet_episode_logs(verbose: bool) -> None:
    """Many in-process episodes: the nodes' per-phase INFO lines would bury the result (-v keeps them)."""
    if not verbose:
        for name in (
            "policies",
            "cosim.sim.world_process",
            "cosim.sim.sensors",
            "cosim.faults",
            "node",
            "bridge",
        ):
            logging.getLogger(name).setLevel(logging.WARNING)


def cmd_compare(args: argparse.Namespace) -> int:
    from cosim.run.compare import CompareInputError, compare, parse_policies, parse_policy_args
    from cosim.scenario import ScenarioError

    _quiet_episode_logs(args.verbose)
    try:
        policies = parse_policies(args.policies)
        policy_args = parse_policy_args(args.policy_args, policies)
        _check_counts(args)
        out = Path(args.out or f"runs/compare-{time.strftime('%Y%m%d-%H%M%S')}")
        with _episode_bar(args.json, "compare") as bar:
            result = compare(
                args.scenarios,
                policies,
                out=out,
                episodes=args.episodes,
                seed=args.seed,
                policy_args=policy_args,
                workers=args.workers,
                ray_address=args.ray,
                on_done=lambda rec: bar.episode_finished(rec["success"]),
                on_total=bar.set_total,
            )
    except (CompareInputError, ScenarioError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.markdown:
        from cosim.run.compare import render_markdown

        Path(args.markdown).write_text(render_markdown(result, command=_command_line(args)))
    if args.json:
        print(json.dumps(result, separators=(",", ":"), allow_nan=False))
    else:
        print(f"{out}/compare.md, compare.json, compare.png")
        sys.stdout.write((out / "compare.md").read_text())
    return 0 if any(c["status"] == "ran" for c in result["cells"]) else 1


def cmd_sweep(args: argparse.Namespace) -> int:
    from cosim.run.compare import CompareInputError, parse_policies, parse_policy_args
    from cosim.run.sweep import combined_markdown, expand_sweeps, load_sweep, run_sweep, sweep_tasks
    from cosim.scenario import ScenarioError

    _quiet_episode_logs(args.verbose)
    try:
        sweeps = [load_sweep(f) for f in expand_sweeps(args.sweeps)]
        names = [sw.name for sw in sweeps]
        if len(set(names)) != len(names):
            raise CompareInputError(
                f"two sweep files have the same name among {names}; names label the output"
            )
        policies = parse_policies(args.policies) if args.policies else None
        policy_args = parse_policy_args(args.policy_args, policies or [])
        _check_counts(args)
    except (CompareInputError, ScenarioError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.validate_only:
        for sw in sweeps:
            print(
                f"{sw.source}: ok ({sw.name}, {len(sw.levels)} values x "
                f"{len(policies or sw.policies)} policies)"
            )
        return 0
    out = Path(args.out or f"runs/sweep-{time.strftime('%Y%m%d-%H%M%S')}")
    results = []
    total = sum(
        len(sweep_tasks(sw, policies or list(sw.policies), args.episodes, policy_args)[0]) for sw in sweeps
    )
    try:
        with _episode_bar(args.json, "sweep") as bar:
            bar.set_total(total)
            for sw in sweeps:
                bar.set_description(sw.name)
                results.append(
                    run_sweep(
                        sw,
                        out=out / sw.name,
                        policies=policies,
                        episodes=args.episodes,
                        policy_args=policy_args,
                        workers=args.workers,
                        ray_address=args.ray,
                        on_done=lambda rec: bar.episode_finished(rec["success"]),
                    )
                )
    except ValueError as err:  # --ray without the package
        print(f"error: {err}", file=sys.stderr)
        return 2
    command = _command_line(args)
    if args.markdown:
        Path(args.markdown).write_text(combined_markdown(results, command))
    if args.json:
        print(json.dumps(results if len(results) > 1 else results[0], separators=(",", ":"), allow_nan=False))
    else:
        for r in results:
            print(f"{out / r['sweep']}: sweep.md, sweep.json, sweep.csv, sweep.png")
        sys.stdout.write(combined_markdown(results, command))
    return 0


def _command_line(args: argparse.Namespace) -> str:
    import shlex

    return "cosim " + " ".join(shlex.quote(a) for a in getattr(args, "argv", []))


def _check_counts(args: argparse.Namespace) -> None:
    from cosim.run.compare import CompareInputError

    for name in ("episodes", "workers"):
        value = getattr(args, name, None)
        if value is not None and value < 1:
            raise CompareInputError(f"--{name}: expected an integer >= 1, got {value}")


def cmd_train(argv: list[str]) -> int:
    from learning.train import main

    return main(argv)


def cmd_eval(argv: list[str]) -> int:
    from learning.evaluate import main

    return main(argv)


def cmd_ship(argv: list[str]) -> int:
    from learning.ship import main

    return main(argv)


def _zenoh_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--zenoh-config",
        metavar="FILE",
        help="Zenoh configuration file (JSON5) of the run's router, merged over the built-in one: "
        "TLS listener, access control (docs/security.md); relative paths from its folder",
    )
    parser.add_argument(
        "--node-zenoh-config",
        metavar="PATH",
        help="every process's Zenoh configuration file, or a folder holding NODE.json5 for each "
        "process (world, camera, lidar, policy, controller, recorder): per-process certificates",
    )


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="cosim",
        description="Sim-to-real co-simulation harness for visual docking (SCOUT Mini, D455, MID-360, DVDP).",
        epilog="Exit status: 0 pass, 1 criteria not met, 2 bad input. Docs: README.md and docs/.",
    )
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging and node logs on stderr")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    r = sub.add_parser(
        "run", help="run a scenario's closed-loop episodes; writes report.json/md, plots, MCAP"
    )
    r.add_argument("scenario", help="scenario file (YAML)")
    r.add_argument("--policy", help="override the scenario's policy (expert | marker | dvdp)")
    r.add_argument("--episodes", type=int, help="override the scenario's episode count")
    r.add_argument("--seed", type=int, help="override the scenario's seed (episode i uses seed + i)")
    r.add_argument(
        "--out",
        help="run folder (default: a new runs/NAME-YYYYmmdd-HHMMSS-xxxxxx); a folder another run is "
        "writing into is refused",
    )
    r.add_argument(
        "--json",
        action="store_true",
        help="print report.json as the last line (and no progress bar)",
    )
    r.add_argument("--in-process", action="store_true", help="all nodes in this process (no Zenoh), faster")
    r.add_argument("--no-record", action="store_true", help="no MCAP recording")
    r.add_argument(
        "--record-images",
        choices=["compressed", "raw"],
        default=None,
        help="camera images in the MCAP: compressed (colour JPEG, depth lossless PNG, as ROS image_transport;"
        " the default) or raw sensor_msgs/Image; overrides the scenario's record.images",
    )
    r.add_argument(
        "--base",
        choices=["direct", "can"],
        default="direct",
        help="direct: the world obeys cmd_vel and publishes odom (default); can: the world answers as a "
        "SCOUT Mini on CAN (protocol v2 frames carried as can_msgs/Frame) and the robot's base node "
        "(ScoutBaseNode) runs between it and the controller",
    )
    r.add_argument(
        "--live",
        nargs="?",
        type=int,
        const=LIVE_AUTO,
        default=None,
        metavar="PORT",
        help="live view for Foxglove on ws://127.0.0.1:PORT; without PORT 8765, or a free port when "
        "another run holds 8765 (the URL is printed); 0: any free port (needs the 'live' extra)",
    )
    _zenoh_arguments(r)
    r.set_defaults(func=cmd_run)

    s = sub.add_parser("suite", help="run every scenario in DIR; pass/fail per scenario")
    s.add_argument("dir", help="folder of scenario files (*.yaml)")
    s.add_argument("--junit", help="write JUnit XML here")
    s.add_argument("--episodes", type=int, help="override every scenario's episode count")
    s.add_argument(
        "--out",
        help="root of the run folders, one per scenario (default: a new runs/suite-YYYYmmdd-HHMMSS-xxxxxx)",
    )
    s.add_argument("--in-process", action="store_true", help="all nodes in this process (no Zenoh), faster")
    s.add_argument(
        "--workers",
        type=int,
        default=1,
        help="scenarios run side by side, each its own run (same verdicts and results as one at a time)",
    )
    s.add_argument("--no-record", action="store_true", help="no MCAP recording")
    s.add_argument(
        "--record-images",
        choices=["compressed", "raw"],
        default=None,
        help="camera images in the MCAP: compressed (the default) or raw; overrides each scenario's",
    )
    _zenoh_arguments(s)
    s.set_defaults(func=cmd_suite)

    tb = sub.add_parser(
        "tables",
        help="the paper's Tables I and II from a cosim eval result, the paper's numbers beside ours",
        description="Reads EVAL.json (cosim eval --out DIR writes DIR/eval.json with one row per "
        "checkpoint) and writes Table I (DVDP against CenterPose, AnyGrasp, PVN3D, Hoang et al.) and "
        "Table II (w/o CrossAtt, w/o Decoder) in the paper's layout: each SR with its Wilson 95 % "
        "interval, the paper's row beside it, and the Kendall tau between the two rankings.",
    )
    tb.add_argument("eval_json", metavar="EVAL.json", help="cosim eval's eval.json")
    tb.add_argument("--out", required=True, help="markdown file to write (e.g. docs/results/tables.md)")
    tb.set_defaults(func=cmd_tables)
    b = sub.add_parser("bench", help="performance figures, each with its baseline from the same run")
    b.add_argument(
        "what",
        nargs="?",
        default="all",
        choices=["all", *BENCH_WHATS, "soak", "chaos"],
        help="section (all: every one but soak and chaos); soak: memory, descriptors and orphans over "
        "many episodes; chaos: a random node killed in every episode (cosim/bench/soak.py)",
    )
    b.add_argument("--json", action="store_true", help="one line of JSON")
    b.add_argument("--quick", action="store_true", help="fewer repetitions")
    add_soak_arguments(b)
    b.set_defaults(func=cmd_bench)

    sc = sub.add_parser("scenario", help="scenario file tools")
    scs = sc.add_subparsers(dest="scenario_command", required=True)
    v = scs.add_parser("validate", help="check a scenario file; exit 0, or 2 with the reason")
    v.add_argument("file", help="scenario file (YAML)")
    v.set_defaults(func=cmd_scenario_validate)
    ref = scs.add_parser("reference", help="print the format reference (docs/scenario_format.md)")
    ref.set_defaults(func=cmd_scenario_reference)

    rp = sub.add_parser("replay", help="publish an MCAP recording back onto Zenoh at its recorded timing")
    rp.add_argument("file", help="MCAP recording (raw or compressed images)")
    rp.add_argument(
        "--keys", nargs="*", help="only these topics (an image topic includes its compressed forms)"
    )
    rp.add_argument(
        "--connect", action="append", default=[], help="Zenoh router endpoint (default: own router)"
    )
    rp.add_argument("--prefix", default="", help="run prefix to put in front of every key")
    rp.add_argument("--speed", type=float, default=1.0, help="playback speed (2: twice as fast)")
    rp.add_argument(
        "--as-recorded",
        action="store_true",
        help="publish compressed images as recorded, on their /compressed topics, instead of "
        "decompressed raw Image on the original topic",
    )
    rp.add_argument(
        "--retime",
        action="store_true",
        help="rebase header stamps to now (the first stamped message gets the host's time), so a "
        "simulation recording feeds nodes running in realtime, e.g. `cosim robot up` on a bench; the "
        "schedule then follows the stamps (a lockstep run's log times are not realtime)",
    )
    rp.add_argument(
        "--zenoh-config",
        metavar="FILE",
        help="Zenoh configuration file (JSON5) merged over the built-in one, e.g. a TLS identity "
        "(docs/security.md)",
    )
    rp.set_defaults(func=cmd_replay)

    from robots.scout_mini import LAUNCH_PATH

    rb = sub.add_parser("robot", help="the real robot: preflight checks, start the stack, dock, record")
    rbs = rb.add_subparsers(dest="robot_command", required=True)

    def robot_common(p: argparse.ArgumentParser, launch: bool) -> None:
        p.add_argument(
            "--connect",
            action="append",
            default=[],
            help="Zenoh router of the robot (zenoh-bridge-ros2dds); default tcp/127.0.0.1:7447"
            + (" (up: none, it hosts its own router)" if p.prog.endswith(" up") else ""),
        )
        p.add_argument("--namespace", default="scout", help="robot namespace of the topics")
        p.add_argument("--prefix", default="", help="key prefix in front of every topic (as the bridge's)")
        if launch:
            p.add_argument(
                "--launch", default=str(LAUNCH_PATH), help="launch description (default: the SCOUT Mini's)"
            )
            p.add_argument(
                "--camera-topics",
                default="scout",
                choices=["scout", "realsense-default"],
                help="the D455 driver's topic names: scout (camera_namespace:=scout, the launch file's) "
                "or realsense-default (realsense-ros without camera_namespace: /camera/camera/...)",
            )

    pf = rbs.add_parser("preflight", help="check every topic, clocks, CAN and the extrinsic; OK/FAIL table")
    robot_common(pf, launch=True)
    pf.add_argument("--timeout", type=float, default=5.0, help="seconds to listen before judging (default 5)")
    rup = rbs.add_parser("up", help="start base node, controller and policy in realtime mode, supervised")
    robot_common(rup, launch=True)
    rup.add_argument(
        "--fake-base",
        action="store_true",
        help="bench without a robot: the base node's bus becomes a python-can virtual bus with a simulated "
        "SCOUT firmware on it, in the base node's process (feed the sensors with `cosim replay --retime`)",
    )
    rup.add_argument(
        "--policy",
        default=None,
        help="the policy node's policy (default: the launch file's, dvdp with the shipped checkpoint)",
    )
    rup.add_argument(
        "--ckpt",
        metavar="PATH",
        default=None,
        help="checkpoint file or training folder of a learned policy (default: the shipped one)",
    )
    rup.add_argument(
        "--can-log",
        metavar="FILE",
        default=None,
        help="log every frame on the base's CAN bus to FILE (python-can format by suffix; .log = candump -l)",
    )
    dk = rbs.add_parser("dock", help="send the docking request and print the typed outcome (exit 0 docked)")
    robot_common(dk, launch=False)
    dk.add_argument("--timeout", type=float, default=300.0, help="give up after this many seconds")
    dk.add_argument(
        "--silence-s",
        type=float,
        default=0.5,
        help="dock/status and feedback silent this long (plus 1 s) once docking runs: controller_lost "
        "(the DockRobot server aborts a goal its controller leaves silent for 0.5 s first)",
    )
    cal = rbs.add_parser(
        "calibrate", help="the dock as the camera and as the LiDAR see it: exit 0 agree, 1 not (extrinsics?)"
    )
    robot_common(cal, launch=True)
    cal.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for a frame and a scan")
    cal.add_argument("--bearing-tol", type=float, default=2.0, help="largest bearing difference, degrees")
    cal.add_argument("--range-tol", type=float, default=0.10, help="largest range difference, metres")
    ud = rbs.add_parser("undock", help="back out of the dock (Nav2 UndockRobot goal); exit 0 undocked")
    robot_common(ud, launch=False)
    ud.add_argument("--timeout", type=float, default=60.0, help="give up (and cancel) after these seconds")
    rec = rbs.add_parser("record", help="MCAP of every robot topic, base state and CAN frames included")
    robot_common(rec, launch=False)
    rec.add_argument("--out", required=True, help="folder for the MCAP file")
    rec.add_argument("--duration", type=float, default=None, help="seconds to record (default: until Ctrl-C)")
    for p_ in (pf, rup, dk, cal, ud, rec):
        p_.set_defaults(func=cmd_robot)

    d = sub.add_parser("dataset", help="expert rollouts -> docking dataset")
    ds = d.add_subparsers(dest="dataset_command", required=True)
    g = ds.add_parser("generate", help="generate (or resume) a dataset")
    g.add_argument("--out", required=True, help="dataset folder (created; rerun the same command to resume)")
    g.add_argument("--samples", type=int, required=True, help="number of samples N (ids 0 .. N-1)")
    g.add_argument("--workers", type=int, default=1, help="worker processes (one core each)")
    g.add_argument("--seed", type=int, default=0, help="dataset seed: sample i is a function of (seed, i)")
    g.add_argument(
        "--scenes", nargs="*", help="scene types to draw from, round-robin by id (default: all six)"
    )
    g.add_argument("--split", type=float, default=0.8, help="fraction of ids in the train split (rest: eval)")
    g.add_argument(
        "--ids",
        metavar="START:STOP",
        default=None,
        help="make only the ids START..STOP-1 of the N-sample set (e.g. 8000:10000, the eval split of "
        "10,000; either side may be empty); another run with other ids, or none, completes the same set",
    )
    g.add_argument(
        "--expert",
        choices=("privileged", "sensors"),
        default="privileged",
        help="privileged: ground-truth pose and scene outlines feed the controller (fast; default); "
        "sensors: the robot's own odometry + IMU + LiDAR stack (docs/dataset_format.md)",
    )
    g.add_argument("--no-progress", action="store_true", help="no progress bar")
    g.add_argument(
        "--ray",
        metavar="ADDRESS",
        default=None,
        help="run on Ray: 'local' starts a private instance, else ray.init(address=ADDRESS); "
        "needs the optional extra [ray] and --out on a shared filesystem",
    )
    g.set_defaults(func=cmd_dataset)
    mf = ds.add_parser("manifest", help="counts, failures, footprint, runs and content hash of a dataset")
    mf.add_argument("dir", help="dataset folder")
    mf.add_argument("--out", required=True, help="manifest JSON to write (e.g. datasets/NAME.json)")
    mf.add_argument("--name", default=None, help="dataset name in the manifest (default: the folder's)")
    mf.add_argument("--no-progress", action="store_true", help="no progress bar")
    mf.set_defaults(func=cmd_dataset_manifest)
    lb = ds.add_parser(
        "labels",
        help="export a dataset's labels and render recipes (no images) as xz chunks for git",
        description="Writes LABELS/labels/ids-FIRST-LAST.npz.xz, one per CHUNK ids, from a generated "
        "dataset: the paths, trajectories, obstacle maps, camera models and metas with the render "
        "recipes (docs/dataset_format.md). A chunk whose ids are not all generated yet is skipped; "
        "rerun as generation goes on.",
    )
    lb.add_argument("dir", help="dataset folder (cosim dataset generate --out)")
    lb.add_argument("--out", required=True, help="label store folder (e.g. datasets/dvdp-v1)")
    lb.add_argument(
        "--ids", metavar="START:STOP", default=None, help="ids to export, whole chunks (default: all)"
    )
    lb.add_argument("--chunk", type=int, default=500, help="ids per chunk file (default 500)")
    lb.add_argument(
        "--allow-missing",
        action="store_true",
        help="write chunks with ids absent from the dataset (a generation known to have finished)",
    )
    lb.add_argument("--no-progress", action="store_true", help="no progress bar")
    lb.set_defaults(func=cmd_dataset_labels)
    rd = ds.add_parser(
        "render",
        help="render a label store's start frames from their recipes into a training cache",
        description="Renders each sample's start frame again from its recipe (the generator's camera "
        "node: the same bytes on the same renderer) and keeps what the model reads: the image at "
        "--input-size and the depth pixels of the --depth-stride sub-sampling, for the frame and its "
        "mirror (docs/dataset_format.md). Chunks already rendered from the same labels are kept; "
        "rerun as labels land. cosim train and cosim eval take the cache as --data.",
    )
    rd.add_argument("labels", help="label store folder (e.g. datasets/dvdp-v1)")
    rd.add_argument(
        "--out", required=True, help="cache folder (e.g. ~/.cache/scout-dock-cosim/render/dvdp-v1-128)"
    )
    rd.add_argument(
        "--input-size", type=int, default=128, help="image size the model reads (dvdp_compact: 128)"
    )
    rd.add_argument(
        "--depth-stride", type=int, default=10, help="depth sub-sampling stride (dvdp_compact: 10)"
    )
    rd.add_argument(
        "--full-res", action="store_true", help="keep the full frames (any model size; 1.5 MB a sample)"
    )
    rd.add_argument("--workers", type=int, default=2, help="render processes (one core each)")
    rd.add_argument(
        "--from-images",
        metavar="DIR",
        default=None,
        help="take the frames from this image dataset (cosim dataset generate --out) instead of rendering",
    )
    rd.add_argument("--no-progress", action="store_true", help="no progress bar")
    rd.set_defaults(func=cmd_dataset_render)
    ce = ds.add_parser(
        "compare-experts",
        help="run the same attempt plans with the privileged and the sensor expert; compare labels",
    )
    ce.add_argument("--plans", type=int, default=100, help="attempt plans (sample ids 0 .. N-1, attempt 0)")
    ce.add_argument("--seed", type=int, default=0, help="dataset seed the plans are drawn with")
    ce.add_argument("--workers", type=int, default=2, help="worker processes")
    ce.add_argument("--out", required=True, help="folder for compare_experts.json and the per-episode rows")
    ce.add_argument("--no-progress", action="store_true", help="no progress bar")
    ce.set_defaults(func=cmd_compare_experts)

    cp = sub.add_parser(
        "compare",
        help="every policy on every scenario with the same seeds: success / errors / failures matrix",
        description="Runs each policy on each scenario (episode i on seed + i for every policy) as "
        "independent in-process episodes on local workers (or Ray) and writes compare.json, "
        "compare.md and a heat map compare.png. The expert is the privileged reference (it reads "
        "the true dock pose). A policy that cannot start is reported as not run. Rerun the same "
        "command to resume: finished episodes are kept in OUT/episodes/.",
    )
    cp.add_argument(
        "scenarios", nargs="+", metavar="SCENARIO_OR_DIR", help="scenario files or folders of them"
    )
    cp.add_argument(
        "--policies",
        default="expert,marker,dvdp",
        help="comma-separated policies, rows of the matrix (default expert,marker,dvdp)",
    )
    cp.add_argument(
        "--policy-args",
        action="append",
        metavar="NAME=MAPPING|FILE",
        help="arguments of one policy as inline YAML/JSON, e.g. dvdp='{ckpt: runs/x}', or a YAML file "
        "mapping policy names to arguments; repeatable; replaces the scenario's policy_args for it",
    )
    cp.add_argument("--episodes", type=int, help="episodes per cell (default: each scenario's count)")
    cp.add_argument("--seed", type=int, help="override every scenario's seed (episode i uses seed + i)")
    cp.add_argument(
        "--workers", type=int, default=1, help="local worker processes, one episode each at a time"
    )
    cp.add_argument(
        "--ray",
        metavar="ADDRESS",
        default=None,
        help="run the episodes as Ray tasks: 'local' starts a private instance, "
        "else ray.init(address=ADDRESS)",
    )
    cp.add_argument("--out", help="output folder (default runs/compare-TIME); rerun with it to resume")
    cp.add_argument(
        "--markdown", metavar="FILE", help="also write the matrix (compare.md) here, e.g. docs/compare.md"
    )
    cp.add_argument("--json", action="store_true", help="print compare.json on stdout (and no progress bar)")
    cp.set_defaults(func=cmd_compare)

    sw = sub.add_parser(
        "sweep",
        help="success and final errors per value of one or two scenario parameters, and the envelope",
        description="Runs each policy at each value of a sweep file's parameters (episode i on seed + i "
        "everywhere) as independent in-process episodes; writes OUT/NAME/sweep.csv, sweep.json, sweep.md "
        "and sweep.png (a curve per policy), and the envelope: the last value up to which the success rate "
        "stays >= the threshold, with an interval from Wilson 95 % bounds. Rerun the same command to "
        "resume. The file format: cosim/run/sweep.py and docs/sweeps.md.",
    )
    sw.add_argument("sweeps", nargs="+", metavar="SWEEP_OR_DIR", help="sweep files (YAML) or folders of them")
    sw.add_argument(
        "--policies", help="comma-separated policies (default: the sweep file's, else expert,marker)"
    )
    sw.add_argument(
        "--policy-args",
        action="append",
        metavar="NAME=MAPPING|FILE",
        help="arguments of one policy (inline YAML/JSON or a YAML file of policy: args), as in cosim compare",
    )
    sw.add_argument("--episodes", type=int, help="episodes per value and policy (default: the sweep file's)")
    sw.add_argument(
        "--workers", type=int, default=1, help="local worker processes, one episode each at a time"
    )
    sw.add_argument(
        "--ray",
        metavar="ADDRESS",
        default=None,
        help="run the episodes as Ray tasks: 'local' starts a private instance, "
        "else ray.init(address=ADDRESS)",
    )
    sw.add_argument(
        "--out", help="output root, one folder per sweep (default runs/sweep-TIME); rerun to resume"
    )
    sw.add_argument("--markdown", metavar="FILE", help="also write the envelope table of all sweeps here")
    sw.add_argument("--json", action="store_true", help="print sweep.json on stdout (and no progress bar)")
    sw.add_argument("--validate-only", action="store_true", help="check the sweep files and exit (0, or 2)")
    sw.set_defaults(func=cmd_sweep)

    from cosim import check_plans  # light at import: numpy and the recording reader

    ck = sub.add_parser(
        "check-plans",
        help="a policy's plans on a recording's camera frames against the driven path and the expert",
        description="Runs the policy node on every N-th colour frame of a recording and compares each "
        "plan with the path the robot then drove (wheel odometry, EKF; ground truth in simulation) and with "
        "the expert's plan from the true dock pose (simulation only): L2 Dis, max distance, FDPE, FDOE "
        "per frame. Writes check_plans.json, check_plans.md and plots/. Exit 0, or 2 on bad input.",
    )
    check_plans.add_arguments(ck)
    ck.set_defaults(func=check_plans.command)

    sub.add_parser("train", help="train a registered policy (see `cosim train --help`)", add_help=False)
    sub.add_parser("eval", help="the paper's offline metrics table (see `cosim eval --help`)", add_help=False)
    sub.add_parser(
        "ship", help="a training run's checkpoint as one release file (`cosim ship --help`)", add_help=False
    )
    return p


#: How each command's ``--out`` is checked before it runs (:mod:`bridge.outputs`): ``dir`` a folder
#: that must be new or empty, or hold the named file of this command's own earlier run (it
#: resumes); ``file`` a file it (re)writes; ``root`` a folder collecting outputs under names of
#: their own. Every subcommand with an ``--out`` option is here (a test walks the parser).
OUT_RULES: dict[str, tuple[str, str | None]] = {
    "cmd_run": ("dir", None),
    "cmd_suite": ("dir", None),
    "cmd_dataset": ("dir", "dataset.json"),
    "cmd_dataset_manifest": ("file", None),
    "cmd_dataset_labels": ("dir", "labels"),
    "cmd_dataset_render": ("dir", "cache.json"),
    "cmd_tables": ("file", None),
    "cmd_compare_experts": ("dir", None),
    "cmd_compare": ("dir", "episodes"),
    "cmd_sweep": ("root", None),
    "cmd_robot": ("root", None),
    "command": ("dir", None),  # check-plans
    "cmd_bench": ("dir", None),  # soak and chaos run folders
}


def check_out(args: argparse.Namespace) -> str | None:
    """Why this command may not write its ``--out``, or None (nothing is created here)."""
    from bridge.outputs import OutputError, output_dir, output_file, output_root

    out = getattr(args, "out", None)
    rule = OUT_RULES.get(getattr(args.func, "__name__", ""))
    try:
        for option in ("junit", "markdown"):  # report files beside a run's folder
            if getattr(args, option, None):
                output_file(getattr(args, option), f"--{option}")
    except OutputError as err:
        return str(err)
    if not out or rule is None:
        return None
    kind, marker = rule
    try:
        if kind == "dir":
            output_dir(out, resume_marker=marker)
        elif kind == "file":
            output_file(out)
        else:
            output_root(out)
    except OutputError as err:
        return str(err)
    return None


#: Commands that run the simulation (MuJoCo); the robot computer installs without it (`.[robot]`).
SIMULATION_COMMANDS = frozenset({"run", "suite", "dataset", "compare", "sweep", "bench", "check-plans"})


def _simulation_missing(command: str) -> str | None:
    """Why ``command`` cannot run here (no MuJoCo installed), or None."""
    if command not in SIMULATION_COMMANDS:
        return None
    try:
        import mujoco  # noqa: F401
    except ImportError as err:
        return (
            f"cosim {command} runs the simulation, which needs MuJoCo ({err}): pip install '.[sim]' "
            "(the robot commands, cosim robot ..., need none)"
        )
    return None


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    os.environ.setdefault("MUJOCO_GL", "egl")
    tune_malloc()
    passthrough = {"train": cmd_train, "eval": cmd_eval, "ship": cmd_ship}
    if argv and argv[0] in passthrough:
        _setup_logging(False)
        return passthrough[argv[0]](argv[1:])
    args = build_parser().parse_args(argv)
    args.argv = list(argv)  # generated tables say which command made them
    _setup_logging(args.verbose)
    problem = check_out(args) or _simulation_missing(argv[0] if argv else "")
    if problem is not None:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
