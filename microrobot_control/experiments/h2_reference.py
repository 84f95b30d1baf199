"""The H2 reference of the paper's 3D scenario: LQG beside the certified design.

The certified design (config/design.yaml) is not an RMS optimum: it minimises an H-infinity
bound under LMI constraints. How far its RMS is from the best a linear controller with the same
information can do is measured here against LQG, the H2-optimal combination of a state
estimate and a quadratic-cost state feedback, in the loop ``simulate`` runs (and the graph,
from a gains file).

Two LQG references, each run with the same measurements, the same model and the same loop
(prediction to the actuation instant, integral of the measured error, saturation) as the
certified design; only the gains differ:

``lqg_design_observer``
    The design's own observer ``L`` and the LQR ``K`` of :func:`compare.lqr_gain` on the
    augmented error model ``[e, e', integral of e]`` (paper Eq. 34-35): the feedback law alone
    compared.
``lqg_kalman``
    The same LQR with the steady-state Kalman gain of :func:`kalman_gain` from the scenario's
    noise statistics (white D, white vision noise): the estimator H2-optimal for them too.

Each LQR is tuned by the rule of ``compare``'s: Bryson's weights
``Q = diag(1 / e_max^2, 0, 1 / i_max^2)``, ``R = 1 / u_bar_max^2`` (the design's budget per
axis), and the lowest 3D RMS error of the scenario over the grid :data:`E_MAX_GRID` x
:data:`I_MAX_GRID` among the settings that saturate no more of their commands than the design
(its start, with the estimate 0.5 mm off, saturates a few) and that hold the design's input
bound from its initial error (LMIs 51-52, by analysis of the gain), as the design must.
Neither estimator models the sinusoids of ``w`` (the design's does not either): within the
observer structure of the package, ``[p, v]`` per axis, this is the H2 reference, not a bound
over every possible controller.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from scipy.linalg import solve_continuous_are

from ..config import Robot, Scenario
from ..control.gains import Gains
from ..errors import MicrorobotError, SynthesisError
from ..model import plant_model
from .compare import lqr_gain


class H2ReferenceError(MicrorobotError):
    """A reference that cannot be made for this scenario or design."""


#: LQR grids (Bryson's rule): the largest position error [m] and integral of it [m s] weighed.
E_MAX_GRID = (2.0e-5, 5.0e-5, 1.0e-4, 2.0e-4, 5.0e-4)
I_MAX_GRID = (5.0e-7, 1.0e-6, 2.0e-6, 4.0e-6, 1.0e-5)
#: The references, in the order they are reported after the design.
REFERENCES = ("lqg_design_observer", "lqg_kalman")


def kalman_gain(a: float, scenario: Scenario, axis: int) -> np.ndarray:
    """Steady-state continuous Kalman gain ``L`` (2,) [1/s, 1/s^2] of one axis.

    The model ``p' = v, v' = -a v + b u + w`` with ``w`` white of intensity ``q`` and the
    measurement ``y = p + n``, ``n`` white of intensity ``r``. The scenario's D is uniform in
    ``[-bound, bound]``, drawn afresh each period ``dt``: variance ``bound^2 / 3``, intensity
    ``q = bound^2 dt / 3`` [(m/s^2)^2 s]; the vision noise of standard deviation ``sigma`` each
    period: ``r = sigma^2 dt`` [m^2 s]. A held D (``uncertainty_hold > 0``) has the intensity
    of its hold instead of ``dt``.
    """
    A, _, C = plant_model(a)
    dt = scenario.dt
    hold = max(scenario.uncertainty_hold, dt)
    bound = float(np.broadcast_to(scenario.uncertainty_bound, (3,))[axis])
    if not (scenario.noise_std > 0.0 and bound > 0.0):
        raise H2ReferenceError(
            f"{scenario.source}: the Kalman gain needs vision noise and an uncertainty D "
            f"(noise_std {scenario.noise_std:g} m, uncertainty_bound {bound:g} m/s^2)"
        )
    q = bound**2 * hold / 3.0
    r = scenario.noise_std**2 * dt
    G = np.array([[0.0], [1.0]])
    P = solve_continuous_are(A.T, C.T, q * (G @ G.T), np.array([[r]]))
    return (P @ C.T / r).ravel()


def lqg_gains(
    design: Gains,
    *,
    e_max: float,
    i_max: float,
    L: np.ndarray | None = None,
    certify: bool = True,
) -> Gains:
    """``design`` with the LQR of :func:`compare.lqr_gain` on every axis (the axis's
    ``u_bar_max``) and, given ``L`` (3, 2), that observer gain.

    With ``certify`` (else they stay the design's, and the certified delay 0), every
    certificate is made for these gains: Theorem 2's by analysis of the given ``K``
    (:func:`~microrobot_control.control.synthesis.analyse_controller`: the smallest attenuation
    it has, its ``Xc``, the input bound from the design's ``X0``, the decay rate
    :data:`DECAY_SHARE` of its slowest pole's), Theorem 1's for a new ``L``
    (:func:`~microrobot_control.control.synthesis.analyse_observer`) and the certified delay,
    so that ``microrobot verify`` and the nodes check LQG gains like any other; the file says
    they are LQG.
    """
    from ..control.certificates import certified_delay

    axes = []
    for i, ax in enumerate(design.axes):
        # without a recorded budget, the whole authority of the coils [m/s^2]: the LQR's scale
        # and the bound its certificate holds
        budget = ax.u_bar_max if ax.u_bar_max is not None else design.b * design.u_max
        settings = {"e_max": e_max, "i_max": i_max, "u_bar_max": budget}
        new = dataclasses.replace(ax, K=lqr_gain(design.a, settings), u_bar_max=budget)
        if L is not None:
            new = dataclasses.replace(new, L=np.asarray(L, dtype=float)[i].copy())
        axes.append(new)
    gains = dataclasses.replace(
        design, axes=(axes[0], axes[1], axes[2]), source=f"LQG from {design.source}"
    )
    if not certify:  # the certificates take longer than a run: only for the gains kept
        return dataclasses.replace(gains, certified_delay=0.0)
    certified = tuple(
        _certify_axis(design.a, ax, i, observer=L is not None) for i, ax in enumerate(gains.axes)
    )
    gains = dataclasses.replace(gains, axes=(certified[0], certified[1], certified[2]))
    return dataclasses.replace(gains, certified_delay=certified_delay(gains))


#: The decay rate certified for an LQG gain, as a share of its slowest closed-loop pole's
#: (the observer's mu, which bounds its poles by -mu/2: twice that share).
DECAY_SHARE = 0.5


def _observer_matrix(a: float, L: np.ndarray) -> np.ndarray:
    A, _, C = plant_model(a)
    return A - np.asarray(L, dtype=float).reshape(2, 1) @ C


def _certify_axis(a: float, ax, index: int, *, observer: bool):
    from ..control.synthesis import analyse_controller, analyse_observer
    from ..model import error_model

    if observer:  # a new L: Theorem 1's certificate at the decay its slowest pole allows
        slowest_obs = -float(np.linalg.eigvals(_observer_matrix(a, ax.L)).real.max())
        mu = 2.0 * DECAY_SHARE * slowest_obs
        ax = dataclasses.replace(ax, mu=mu, Po=analyse_observer(a, ax.L, mu=mu))
    A, B, _ = error_model(a)
    slowest = -float(np.linalg.eigvals(A - B @ ax.K.reshape(1, 3)).real.max())
    alpha = DECAY_SHARE * slowest
    found = analyse_controller(
        a,
        ax.K,
        Cz=ax.Cz,
        X0=ax.X0 if ax.X0 is not None else np.zeros(3),
        u_bar_max=ax.u_bar_max,
        alpha=alpha,
        axis="xyz"[index],
    )
    return dataclasses.replace(ax, Xc=found.Xc, lambda_=found.lambda_, alpha=alpha)


def _run(robot: Robot, scenario: Scenario, gains: Gains, seed: int | None):
    from .simulation import simulate

    return simulate(robot, scenario, gains, seed=seed, logs=False).metrics


def tune_lqg(
    robot: Robot,
    scenario: Scenario,
    design: Gains,
    *,
    L: np.ndarray | None = None,
    saturation_allowed: float = 0.0,
) -> tuple[Gains, float, float]:
    """The LQG of the grid with the lowest 3D RMS error (the scenario's seed) among the settings
    that saturate no more of their commands than ``saturation_allowed`` and carry the design's
    certificates (:func:`lqg_gains`: the input bound from the design's initial error among
    them, as the LMI design must); ``(gains, e_max, i_max)``. Raises H2ReferenceError if none
    does."""

    candidates = []
    for e_max in E_MAX_GRID:
        for i_max in I_MAX_GRID:
            gains = lqg_gains(design, e_max=e_max, i_max=i_max, L=L, certify=False)
            m = _run(robot, scenario, gains, None)
            if m.saturated_fraction <= saturation_allowed:
                candidates.append((m.rms_error_m, e_max, i_max))
    for _, e_max, i_max in sorted(candidates):
        try:
            return lqg_gains(design, e_max=e_max, i_max=i_max, L=L), e_max, i_max
        except SynthesisError:  # this LQR can exceed the input bound: not a fair rival
            continue
    raise H2ReferenceError(
        f"no LQR setting of the grid both saturates at most {saturation_allowed:.3%} of its "
        "commands and holds the design's input bound"
    )


def h2_reference(
    robot: Robot, scenario: Scenario, design: Gains, *, seeds: tuple[int, ...] = ()
) -> dict[str, Any]:
    """The design and the two LQG references in ``scenario``.

    Returns ``{"controllers": {name: {...}}, "ratio": {reference: design RMS / its RMS}}``;
    each controller's entry has ``rms_error_m``, ``max_error_m``, ``saturated_fraction`` and
    ``certified_delay_s`` on the scenario's seed, the LQR settings, and, with ``seeds``,
    ``rms_error_seeds_m`` (one per seed) and their mean ``rms_error_mean_m``.
    """
    kalman = np.stack([kalman_gain(design.a, scenario, i) for i in range(3)])
    # The scenario starts with the estimate 0.5 mm off: the design saturates in that transient,
    # and an LQG may as much, no more.
    allowed = _run(robot, scenario, design, None).saturated_fraction
    references = {
        "lqg_design_observer": tune_lqg(robot, scenario, design, saturation_allowed=allowed),
        "lqg_kalman": tune_lqg(robot, scenario, design, L=kalman, saturation_allowed=allowed),
    }
    runs: dict[str, tuple[Gains, float | None, float | None]] = {"design": (design, None, None)}
    runs.update(references)
    out: dict[str, Any] = {"controllers": {}, "ratio": {}}
    for name, (gains, e_max, i_max) in runs.items():
        m = _run(robot, scenario, gains, None)
        entry: dict[str, Any] = {
            "rms_error_m": m.rms_error_m,
            "max_error_m": m.max_error_m,
            "saturated_fraction": m.saturated_fraction,
            "certified_delay_s": gains.certified_delay,
            "e_max_m": e_max,
            "i_max_ms": i_max,
            "K_x": [float(k) for k in gains.axes[0].K],
            "L_x": [float(v) for v in gains.axes[0].L],
        }
        if seeds:
            per_seed = [_run(robot, scenario, gains, s).rms_error_m for s in seeds]
            entry["rms_error_seeds_m"] = per_seed
            entry["rms_error_mean_m"] = float(np.mean(per_seed))
        out["controllers"][name] = entry
    key = "rms_error_mean_m" if seeds else "rms_error_m"
    design_rms = out["controllers"]["design"][key]
    for name in REFERENCES:
        out["ratio"][name] = design_rms / out["controllers"][name][key]
    out["gains"] = {name: gains for name, (gains, _, _) in runs.items()}
    return out


def format_table(result: dict[str, Any]) -> str:
    """The bound as a text table (um, ms)."""
    seeds = "rms_error_mean_m" in result["controllers"]["design"]
    head = (
        f"{'controller':<22} {'RMS um':>8} {'max um':>8} {'saturated':>10} "
        f"{'delay ms':>9} {'e_max um':>9} {'i_max um s':>11}"
        + (f" {'mean RMS um':>12}" if seeds else "")
    )
    lines = [head, "-" * len(head)]
    for name, c in result["controllers"].items():
        e_max = "-" if c["e_max_m"] is None else f"{c['e_max_m'] * 1e6:g}"
        i_max = "-" if c["i_max_ms"] is None else f"{c['i_max_ms'] * 1e6:g}"
        lines.append(
            f"{name:<22} {c['rms_error_m'] * 1e6:>8.3f} {c['max_error_m'] * 1e6:>8.2f} "
            f"{c['saturated_fraction'] * 100:>9.3f}% {c['certified_delay_s'] * 1e3:>9.3g} "
            f"{e_max:>9} {i_max:>11}" + (f" {c['rms_error_mean_m'] * 1e6:>12.3f}" if seeds else "")
        )
    for name, ratio in result["ratio"].items():
        lines.append(f"  design RMS / {name} RMS = {ratio:.3f}")
    return "\n".join(lines)


def cmd_h2_reference(args: Any) -> int:
    """``microrobot h2-reference``: print the table; ``--json``; ``--write-gains DIR`` writes
    each reference as a gains file (``gains_<name>.yaml``) the graph runs with
    (``scripts/run_graph --gains``)."""
    import json
    from pathlib import Path

    from .. import __version__
    from ..config import config_path, load_robot, load_scenario
    from ..control.gains import read_gains, write_gains

    robot = load_robot(args.robot or config_path("robot.yaml"))
    scenario = load_scenario(args.scenario or config_path("scenario_paper.yaml"))
    design = read_gains(args.gains or config_path("gains.yaml"))
    if args.seeds < 0:
        raise MicrorobotError(f"--seeds must be >= 0, got {args.seeds}")
    seeds = tuple(range(1, args.seeds + 1))
    result = h2_reference(robot, scenario, design, seeds=seeds)
    print(
        f"H2 reference: {scenario.source}, {scenario.duration:g} s, seed {scenario.seed}"
        + (f", and seeds 1..{args.seeds}" if seeds else "")
        + f"; design {design.source}"
    )
    print(format_table(result))
    gains = result.pop("gains")
    if args.json:
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(result, indent=2) + "\n")
        print(f"  wrote {path}")
    if args.write_gains:
        folder = Path(args.write_gains)
        folder.mkdir(parents=True, exist_ok=True)
        for name in REFERENCES:
            c = result["controllers"][name]
            header = (
                f"microrobot_control {__version__} gains: {name}, an LQG reference, not an LMI "
                f"design\nK by LQR (e_max {c['e_max_m']:g} m, i_max {c['i_max_ms']:g} m s), L "
                + ("the design's" if name == "lqg_design_observer" else "steady-state Kalman")
                + f"; from {design.source}\ncertificates by analysis of these gains "
                f"(lambda_x {gains[name].axes[0].lambda_:.4g}), certified delay "
                f"{gains[name].certified_delay * 1e3:g} ms (microrobot verify FILE)"
            )
            path = folder / f"gains_{name}.yaml"
            write_gains(path, gains[name], header=header)
            print(f"  wrote {path}")
    return 0


def add_arguments(p) -> None:
    """The ``h2-reference`` subcommand's arguments."""
    p.add_argument("--robot", default=None, help="robot file (default: config/robot.yaml)")
    p.add_argument(
        "--scenario", default=None, help="scenario file (default: config/scenario_paper.yaml)"
    )
    p.add_argument("--gains", default=None, help="the design (default: config/gains.yaml)")
    p.add_argument(
        "--seeds", type=int, default=0, help="also run seeds 1..N and compare their mean RMS"
    )
    p.add_argument("--json", default=None, help="write the table as JSON here")
    p.add_argument("--write-gains", default=None, metavar="DIR", help="write the LQG gains here")
