"""``microrobot``: the offline tool (synthesize, verify, simulate, report, make-reference-bag).

Expected user errors (bad files, infeasible designs) print one line on stderr and exit 2; a
design that fails verification exits 1.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from . import __version__
from .actuation.saturation import POLICIES
from .config import AXES, config_path, load_robot, load_scenario
from .errors import MicrorobotError
from .world.timing import DEFAULT_COAST_TIME, add_timing_arguments, describe, timing_from_arguments

EXIT_FAIL = 1
EXIT_USAGE = 2


def _default(name: str) -> str:
    return str(config_path(name))


def _um(x: float) -> str:
    """A length for people: micrometres, or millimetres from 1 mm on."""
    return f"{x * 1e3:.2f} mm" if abs(x) >= 1e-3 else f"{x * 1e6:.2f} um"


def _add_model_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", default=None, help="robot file (default: config/robot.yaml)")
    p.add_argument(
        "--scenario", default=None, help="scenario file (default: config/scenario_paper.yaml)"
    )


def _load_model(args):
    robot = load_robot(args.robot or _default("robot.yaml"))
    scenario = load_scenario(args.scenario or _default("scenario_paper.yaml"))
    return robot, scenario


def cmd_synthesize(args) -> int:
    import dataclasses

    from .control.certificates import certified_delay, format_table, summarize, verify_gains
    from .control.design import load_design, synthesize
    from .control.gains import write_gains

    robot, scenario = _load_model(args)
    if args.camera_rate is not None:
        if not (args.camera_rate > 0.0 and args.camera_rate < float("inf")):
            raise MicrorobotError(f"--camera-rate must be positive, got {args.camera_rate:g}")
        # The loop is sampled at the camera's frames: design and certify for that period.
        scenario = dataclasses.replace(scenario, sample_rate=float(args.camera_rate))
    if args.latency is not None and not (0.0 <= args.latency < 1.0):
        raise MicrorobotError(f"--latency must be in [0, 1) s, got {args.latency:g}")
    design_file = args.design or _default("design_paper.yaml" if args.paper else "design.yaml")
    settings = load_design(design_file, scenario)
    gains, report = synthesize(robot, scenario, settings, minimize_lambda=args.minimize_lambda)
    gains = dataclasses.replace(gains, certified_delay=certified_delay(gains))
    checks = verify_gains(gains)
    groups = summarize(checks)
    print(
        f"robot {robot.source}: a = {robot.a:.5g} 1/s, b = {robot.b:.5g} (m/s^2)/(T/m), "
        f"u_max = {robot.u_max:.5g} T/m (F_max = {robot.max_force:g} N)"
    )
    print(f"design {design_file}: formulation {settings.formulation}")
    for i, name in enumerate(AXES):
        ax = gains.axes[i]
        lam = (
            f"lambda_min = {ax.lambda_:.6g}"
            if args.minimize_lambda
            else f"lambda = {ax.lambda_:.6g}"
        )
        print(
            f"  {name}: K = [{ax.K[0]:.6g}, {ax.K[1]:.6g}, {ax.K[2]:.6g}]  "
            f"L = [{ax.L[0]:.6g}, {ax.L[1]:.6g}]  {lam}  mu = {ax.mu:g}  "
            f"u_bar_max = {report.u_bar_max[i]:.4g} m/s^2"
        )
    print(f"solver time (Clarabel, {2 * len(AXES)} problems): {report.solve_time * 1e3:.1f} ms")
    print(
        f"sampled at {1.0 / gains.sample_period:g} Hz; certified delay (latency the sampled "
        f"loop stays stable with) {gains.certified_delay * 1e3:g} ms"
    )
    if args.latency is not None and gains.certified_delay + 1e-12 < args.latency:
        print(
            f"error: the design is certified for {gains.certified_delay * 1e3:g} ms of latency, "
            f"less than --latency {args.latency * 1e3:g} ms; {args.out} not written (a design "
            "with a slower loop, e.g. config/design_realtime.yaml, tolerates more)",
            file=sys.stderr,
        )
        return EXIT_FAIL
    if not all(groups.values()):
        print(format_table(checks))
        failing = ", ".join(k for k, v in groups.items() if not v)
        print(
            f"error: the design fails verification ({failing}); {args.out} not written",
            file=sys.stderr,
        )
        return EXIT_FAIL
    header = (
        f"microrobot_control {__version__} gains: formulation {settings.formulation}\n"
        f"robot {robot.source}, scenario {scenario.source}, design {design_file}"
        + (", lambda minimised" if args.minimize_lambda else "")
        + f"\nsampled at {1.0 / gains.sample_period:g} Hz, certified delay "
        f"{gains.certified_delay * 1e3:g} ms"
        + "\nverified: observer, controller, sampled-loop and gap certificates hold "
        "(microrobot verify FILE)"
    )
    out = Path(args.out)
    if out.parent and not out.parent.exists():
        out.parent.mkdir(parents=True)
    write_gains(out, gains, header=header)
    print(f"verified; wrote {out}")
    return 0


def cmd_verify(args) -> int:
    from .control.certificates import format_table, summarize, verify_gains
    from .control.gains import read_gains

    gains = read_gains(args.file)
    checks = verify_gains(gains)
    print(format_table(checks))
    groups = summarize(checks)
    names = {
        "observer": "observer certificate (Theorem 1)",
        "controller": "controller certificate (Theorem 2, LMIs 51-52)",
        "loop": "sampled closed loop",
        "gaps": "observer on stamps, every gap (lost frames)",
    }
    if groups.get("loop"):
        from .control.certificates import DELAY_MISMATCH, delay_margin

        ms = 1e3 * gains.sample_period
        plain = [delay_margin(ax, gains.a, gains.sample_period) for ax in gains.axes]
        predicted = [
            delay_margin(ax, gains.a, gains.sample_period, predict=True, mismatch=DELAY_MISMATCH)
            for ax in gains.axes
        ]
        print(
            "delay margin of the sampled loop (latency it stays stable with): without "
            "prediction "
            + ", ".join(f"{n} {m * ms:g} ms" for n, m in zip(AXES, plain, strict=True))
            + f"; predicting over the latency, drag and gain within +/-{DELAY_MISMATCH * 100:g} %: "
            + ", ".join(f"{n} {m * ms:g} ms" for n, m in zip(AXES, predicted, strict=True))
        )
        print(f"certified delay recorded in the file: {gains.certified_delay * 1e3:g} ms")
    for group, ok in groups.items():
        failing = sorted({c.axis for c in checks if c.group == group and not c.ok})
        print(f"{names[group]}: {'holds' if ok else 'FAILS on ' + ', '.join(failing)}")
    if all(groups.values()):
        print(f"{args.file}: every certificate holds")
        return 0
    print(f"{args.file}: verification failed", file=sys.stderr)
    return EXIT_FAIL


def cmd_simulate(args) -> int:
    from .control.gains import read_gains
    from .experiments.simulation import simulate

    robot, scenario = _load_model(args)
    if args.gains is None:
        from .control.design import load_design, synthesize

        settings = load_design(_default("design.yaml"), scenario)
        gains, _ = synthesize(robot, scenario, settings)
        gains_name = "default design (synthesised now)"
    else:
        gains = read_gains(args.gains)
        gains_name = args.gains
    if args.duration is not None and args.duration <= scenario.settle_time:
        raise MicrorobotError(
            f"--duration {args.duration:g} must exceed the scenario's settle_time "
            f"{scenario.settle_time:g} s"
        )
    run_seed = scenario.seed if args.seed is None else args.seed
    timing = timing_from_arguments(args, seed=run_seed)
    result = simulate(
        robot,
        scenario,
        gains,
        duration=args.duration,
        seed=args.seed,
        timing=timing,
        coast_time=args.coast_time,
        coast=args.coast,
        saturation=args.saturation,
    )
    m = result.metrics
    print(f"simulated {m.duration_s:.1f} s at {scenario.sample_rate:g} Hz, gains {gains_name}")
    print(f"  timing: {describe(timing, scenario.sample_rate)}")
    print(f"  after {m.settle_time_s:g} s:")
    print(
        f"    RMS 3D tracking error   {_um(m.rms_error_m)}  "
        f"(x {_um(m.rms_error_axis_m[0])}, y {_um(m.rms_error_axis_m[1])}, "
        f"z {_um(m.rms_error_axis_m[2])})"
    )
    print(f"    max 3D tracking error   {_um(m.max_error_m)}")
    print(
        f"    RMS estimation error    {_um(m.rms_estimation_error_m)} (position), "
        f"{m.rms_velocity_estimation_error_mps * 1e3:.3f} mm/s (velocity)"
    )
    print(
        f"  whole run: peak |u| {m.peak_gradient_Tpm:.5f} T/m of {gains.u_max:.5f} "
        f"(force {m.peak_force_N:.3g} N), saturated {m.saturated_fraction * 100:.3f} % of "
        "commands"
    )
    print(
        f"    RMS error, last 10 s    {_um(m.rms_error_last_10s_m)}; "
        f"{'RUNAWAY: the error exceeded 5 mm' if m.runaway else 'no runaway (error < 5 mm)'}"
    )
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        assert result.log is not None  # simulate() above keeps the logs (logs=True, its default)
        result.log.save(out / "log.npz")
        (out / "metrics.json").write_text(json.dumps(m.as_dict(), indent=2) + "\n")
        print(f"  wrote {out / 'log.npz'} and {out / 'metrics.json'}")
    if args.json:
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(m.as_dict(), indent=2) + "\n")
    if args.compare:
        rows = [(gains_name, m)]
        for other in args.compare:
            rows.append(
                (
                    other,
                    simulate(
                        robot,
                        scenario,
                        read_gains(other),
                        duration=args.duration,
                        seed=args.seed,
                        timing=timing,
                        coast_time=args.coast_time,
                        coast=args.coast,
                        saturation=args.saturation,
                    ).metrics,
                )
            )
        print("  same scenario, seed and reference:")
        print(
            f"    {'gains':<40} {'RMS error':>12} {'max error':>12} {'peak |u| T/m':>13} "
            f"{'saturated':>10}"
        )
        for name, metrics in rows:
            print(
                f"    {name[-40:]:<40} {_um(metrics.rms_error_m):>12} "
                f"{_um(metrics.max_error_m):>12} "
                f"{metrics.peak_gradient_Tpm:>13.5f} {metrics.saturated_fraction * 100:>9.3f}%"
            )
    return 0


def cmd_timeline(args) -> int:
    from .bags import read_session
    from .experiments.timeline import format_timeline, session_timeline

    session = read_session(args.bag, require=("measured_position", "applied_gradient"))
    timeline = session_timeline(session)
    print(format_timeline(timeline))
    if args.json:
        try:
            Path(args.json).write_text(json.dumps(timeline.as_dict(), indent=1), encoding="utf-8")
        except OSError as exc:
            raise MicrorobotError(f"{args.json}: {exc.strerror}") from None
    return 0


def cmd_report(args) -> int:
    from .bags import read_session
    from .experiments.report import REQUIRED, analyze, format_report, write_figures

    if args.settle < 0:
        raise MicrorobotError(f"--settle {args.settle:g} must not be negative")
    session = read_session(args.bag, require=REQUIRED)
    report = analyze(session, settle_s=args.settle)
    phantom = None
    if args.phantom != "none":
        from .config import load_robot
        from .experiments.report import with_wall_metrics
        from .world.vessel import load_phantom

        phantom = load_phantom(args.phantom or _default("vessel_phantom.yaml"))
        robot = load_robot(args.robot or _default("robot.yaml"))
        report = with_wall_metrics(report, phantom, robot.radius)
    from dataclasses import replace

    from .bags import read_coil_currents

    currents = read_coil_currents(args.bag)
    temperatures = None
    if currents is not None and args.coils != "none":
        from .actuation.coils import load_coils
        from .experiments.report import coil_summary

        coils = load_coils(args.coils or _default("ema_coils.yaml"))
        summary, temperatures = coil_summary(currents, coils)
        report = replace(report, metrics=replace(report.metrics, coils=summary))
    print(format_report(report))
    if args.out:
        paths = write_figures(report, args.out, phantom=phantom)
        if temperatures is not None:
            from .experiments.report import write_coil_figure

            paths.append(write_coil_figure(currents, temperatures, args.out))
        print(f"  wrote {len(paths)} figures into {args.out}")
    if args.json:
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(report.metrics.as_dict(), indent=2) + "\n")
        print(f"  wrote {path}")
    return 0


def cmd_bag_repair(args) -> int:
    from .bags.repair import repair_bag

    report = repair_bag(args.bag, out=args.out)
    end = (
        "the file ended inside a record (the unclosed chunk, lost)"
        if report.truncated
        else ("the file ended on a record")
    )
    print(
        f"{report.source}: {report.messages} messages on {len(report.topics)} topics, "
        f"{report.span_s:.3f} s, recovered into {report.output}; {end}"
    )
    return 0


def cmd_make_reference_bag(args) -> int:
    from .bags import synthetic_reference, write_reference_bag

    if not args.duration > 0 or not args.rate > 0:
        raise MicrorobotError("--duration and --rate must be positive")
    if args.branch:
        from .config import load_robot
        from .world.reference import centerline_reference, fitting_path
        from .world.vessel import load_phantom

        phantom = load_phantom(args.phantom or _default("vessel_phantom.yaml"))
        robot = load_robot(args.robot or _default("robot.yaml"))
        path = phantom.path_to(args.branch)
        try:
            points = fitting_path(
                path.points,
                path.radii,
                robot_radius=robot.radius,
                clearance=args.clearance,
                depth=lambda q: -phantom.signed_distance(q),
            )
            t_ns, p, v, a = centerline_reference(
                points, duration_s=args.duration, rate_hz=args.rate
            )
        except ValueError as exc:
            raise MicrorobotError(str(exc)) from None
        generator = (
            "microrobot_control.world.reference.centerline_reference along the phantom from its "
            f"root toward the end of {args.branch} and back, as far as the robot (radius "
            f"{robot.radius:g} m) fits with {args.clearance:g} m clearance (synthetic, not an "
            "operator)"
        )
        how = f"--branch {args.branch} --clearance {args.clearance:g}"
    else:
        t_ns, p, v, a = synthetic_reference(
            duration_s=args.duration, rate_hz=args.rate, seed=args.seed
        )
        generator = "microrobot_control.bags.synthetic_reference (synthetic, not an operator)"
        how = f"--seed {args.seed}"
    notes = {
        "generator": generator,
        "command": (
            f"microrobot make-reference-bag --out DIR --duration {args.duration:g} "
            f"--rate {args.rate:g} {how}"
        ),
    }
    write_reference_bag(args.out, t_ns, p, v, a, custom_data=notes)
    span = p - p[0]
    print(
        f"wrote {args.out}: {len(t_ns)} samples on /reference at {args.rate:g} Hz, "
        f"{(t_ns[-1] - t_ns[0]) * 1e-9:.3f} s, {how.lstrip('-')}; excursion "
        + ", ".join(
            f"{name} {_um(lo)}..{_um(hi)}"
            for name, lo, hi in zip(AXES, span.min(axis=0), span.max(axis=0), strict=True)
        )
    )
    return 0


def cmd_compare(args) -> int:
    from .experiments.compare import cmd_compare as run_compare

    return run_compare(args)


def cmd_h2_reference(args) -> int:
    from .experiments.h2_reference import cmd_h2_reference as run_h2_reference

    return run_h2_reference(args)


def cmd_montecarlo(args) -> int:
    from .experiments.montecarlo import cmd_montecarlo as run_montecarlo

    return run_montecarlo(args)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="microrobot",
        description="Observer-based LMI control of a magnetic microrobot: offline tools.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("synthesize", help="solve the LMIs per axis and write a verified gains file")
    _add_model_args(p)
    p.add_argument(
        "--design", default=None, help="design settings file (default: config/design.yaml)"
    )
    p.add_argument(
        "--paper",
        action="store_true",
        help="the paper's unweighted formulation and Table 3 settings (config/design_paper.yaml)",
    )
    p.add_argument(
        "--minimize-lambda",
        action="store_true",
        help="find the smallest attenuation the force limit allows",
    )
    p.add_argument(
        "--camera-rate",
        type=float,
        default=None,
        metavar="HZ",
        help="frames per second the loop is sampled at (default: the scenario's sample rate)",
    )
    p.add_argument(
        "--latency",
        type=float,
        default=None,
        metavar="S",
        help="measurement-to-actuation latency the design must be certified for [s]: fail "
        "(exit 1) if its delay margin is shorter",
    )
    p.add_argument("--out", required=True, help="gains file to write (ROS 2 parameter YAML)")
    p.set_defaults(func=cmd_synthesize)

    p = sub.add_parser("verify", help="recheck every certificate of a gains file with numpy")
    p.add_argument("file", help="gains file")
    p.set_defaults(func=cmd_verify)

    p = sub.add_parser("simulate", help="run the 3D closed loop in-process")
    _add_model_args(p)
    p.add_argument(
        "--gains", default=None, help="gains file (default: synthesise the default design)"
    )
    p.add_argument("--duration", type=float, default=None, help="seconds (default: the scenario's)")
    p.add_argument("--seed", type=int, default=None, help="overrides the scenario's seed")
    add_timing_arguments(p)
    p.add_argument(
        "--coast-time",
        type=float,
        default=DEFAULT_COAST_TIME,
        metavar="S",
        help="a command acts at most this long after its frame's exposure, then zero "
        f"(default {DEFAULT_COAST_TIME:g} s)",
    )
    p.add_argument(
        "--coast",
        choices=("predict", "hold"),
        default="predict",
        help="through lost frames: command on the observer's prediction (default) or hold the "
        "last command to its deadline (what the lock-step graph does)",
    )
    p.add_argument(
        "--saturation",
        choices=POLICIES,
        default="clip",
        help="the coils' limit per axis (default, the paper's) or on the whole vector, its "
        "direction kept (scale): the coil driver's saturation parameter",
    )
    p.add_argument("--out", default=None, help="folder for log.npz and metrics.json")
    p.add_argument("--json", default=None, help="write the metrics as JSON to this file")
    p.add_argument(
        "--compare",
        action="append",
        default=[],
        metavar="GAINS",
        help="also run these gains on the same scenario and print them side by side",
    )
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("report", help="metrics and figures of a recorded graph session")
    p.add_argument("bag", help="rosbag2 directory recorded by bag_recorder")
    p.add_argument("--out", default=None, help="folder for the PNG figures")
    p.add_argument(
        "--phantom",
        default=None,
        help="vessel phantom drawn in the tracking figures, and against which clearance and "
        "wall contacts are reported when the robot started in its lumen (default: "
        "config/vessel_phantom.yaml; 'none' for no vessel)",
    )
    p.add_argument(
        "--robot", default=None, help="robot file, for its radius (default: config/robot.yaml)"
    )
    p.add_argument(
        "--coils",
        default=None,
        help="coil set of a session with coil_currents, for energy and temperatures (default: "
        "config/ema_coils.yaml; 'none' to skip)",
    )
    p.add_argument("--json", default=None, help="write the metrics as JSON to this file")
    p.add_argument(
        "--settle",
        type=float,
        default=1.0,
        help="errors count from this long after the first ground truth [s] (default 1)",
    )
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("bag-repair", help="recover a bag whose recorder died (kill -9, crash)")
    p.add_argument("bag", help="the bag directory (or its .mcap file) left unclosed")
    p.add_argument("--out", default=None, help="the bag to write (default: BAG_repaired)")
    p.set_defaults(func=cmd_bag_repair)

    p = sub.add_parser("timeline", help="which process fell behind, second by second, in a bag")
    p.add_argument("bag", help="rosbag2 directory recorded by bag_recorder")
    p.add_argument("--json", default=None, help="write the timeline as JSON to this file")
    p.set_defaults(func=cmd_timeline)

    p = sub.add_parser(
        "make-reference-bag", help="write a synthetic smooth 3D reference as a rosbag2 bag"
    )
    p.add_argument("--out", required=True, help="bag directory to create (must not exist)")
    p.add_argument("--duration", type=float, default=60.0, help="seconds (default 60)")
    p.add_argument("--rate", type=float, default=1000.0, help="samples per second (default 1000)")
    p.add_argument("--seed", type=int, default=0, help="seed of the trajectory (default 0)")
    p.add_argument(
        "--branch",
        default=None,
        help="instead: out and back along the vessel phantom, root to this branch",
    )
    p.add_argument(
        "--phantom", default=None, help="phantom for --branch (default: config/vessel_phantom.yaml)"
    )
    p.add_argument(
        "--robot",
        default=None,
        help="robot for --branch, for its radius (default: config/robot.yaml)",
    )
    p.add_argument(
        "--clearance",
        type=float,
        default=20e-6,
        help="--branch: gap kept between the robot and the wall [m] (default 2e-5)",
    )
    p.set_defaults(func=cmd_make_reference_bag)
    p = sub.add_parser("compare", help="1D comparison: LMI designs vs GPC, PID, LQG (Sec. 4.1)")
    _add_model_args(p)
    p.add_argument("--seed", type=int, default=0, help="seed of D and of the noise (default 0)")
    p.add_argument("--json", default=None, help="write the metrics as JSON to this file")
    p.add_argument(
        "--out", default=None, help="folder for the PNG figures (with --montecarlo: one)"
    )
    g = p.add_argument_group("robustness campaign")
    g.add_argument(
        "--montecarlo",
        type=int,
        default=None,
        metavar="N",
        help="run every controller on N perturbed cases (and their nominal runs) instead",
    )
    g.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    g.add_argument(
        "--range",
        action="append",
        default=None,
        metavar="AXIS=LOW:HIGH",
        help="a perturbation's range (repeatable; axes and defaults in docs/robustness.md)",
    )
    g.add_argument(
        "--design",
        action="append",
        default=None,
        metavar="FILE",
        help="an LMI design file run as one more controller (repeatable)",
    )
    g.add_argument(
        "--all-cases",
        action="store_true",
        help="keep the draws beyond the coils' authority instead of drawing them again",
    )
    p.set_defaults(func=cmd_compare)

    from .experiments.h2_reference import add_arguments as add_h2_arguments

    p = sub.add_parser("h2-reference", help="3D LQG references beside the certified design")
    add_h2_arguments(p)
    p.set_defaults(func=cmd_h2_reference)

    from .experiments.montecarlo import add_arguments as add_montecarlo_arguments

    p = sub.add_parser("montecarlo", help="closed-loop runs with mismatch, seeds, start offsets")
    add_montecarlo_arguments(p)
    p.set_defaults(func=cmd_montecarlo)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except MicrorobotError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
