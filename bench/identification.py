"""The README's identification figures (section "Identification", issue 9): run its command chain, keep one file.

Runs, from the checkout and in this process (``uarr.deploy.cli.main``), the README's commands with their
outputs in ``out/identification/``:

1. ``uarr record-drive --scenario commissioning_drive --params services/identify/roller_pm30.toml`` twice:
   drive_a (the scenario's seed 901) and drive_b (``--seed 902``);
2. ``uarr identify drive_a.mcap --out identified.toml`` (NSGA-II 40 x 30 + least squares, default workers);
3. ``uarr validate drive_b.mcap`` with the identified file (the README's validation), the true parameters
   (``roller_pm30.toml``: measured start and ``--start fit``), the identified ones with ``--start fit``, and the
   shipped defaults (``shared/model/roller_22t.toml``: the "weak test" sentence);
4. the marked test's small run (``services/identify/test_cli.py``: a jitter-free drive, seeds 11 / 12, NSGA-II
   16 x 3 on seed 3, two workers), for the Result paragraph's aside;
5. ``bench/identifiability.py`` (subprocess) plain and with ``--mu-variation 0.01, 0.03, 0.05``;

plus the drives' facts read back from the recordings (duration, the drum's distance from the truth channel, the
joint encoder's mean at rest against the true articulation). Everything lands in
``bench/results/identification.json``: identify's OUT.json report, each validation.json, each identifiability
JSON, the truth (roller_pm30.toml), the command lines, evaluation counts and wall times.

Determinism: every figure depends on the code only, except the wall times. The drives are seeded (901, 902;
sensor noise and the command path's jitter), NSGA-II runs on ``--seed 1`` (pymoo's generator, checkpointed),
the least squares and the start fits are deterministic, and the process pool evaluates bit for bit like the
process (``test_the_process_pool_evaluates_like_the_process``), so the worker count does not change a result.
The replay is compiled with ``-O2`` (no ``-march=native``): another C compiler or libm could move the last bits.
Machine-dependent: every ``wall_s`` (the ``wall_s`` map, ``identify.wall_s``, ``small_run.wall_s``,
``identifiability.*.wall_s``).

The README's blocks are rendered from the file by ``readme_result``, ``readme_identifiability`` and
``readme_limits`` (``bench/readme_blocks.py``).

Usage: python bench/identification.py
Prints the figures (the rendered blocks); the last line is the results file's object as one JSON line.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results" / "identification.json"
WORK = "out/identification"  # relative to the checkout, like the README's commands
TRUTH = "services/identify/roller_pm30.toml"
SHIPPED = "shared/model/roller_22t.toml"
MU_VARIATIONS = (0.0, 0.01, 0.03, 0.05)  # bench/identifiability.py runs (0.0: no --mu-variation)
Q_NAMES = ("cy_front", "cy_rear", "cx_front", "cx_rear", "iz_front_kgm2", "iz_rear_kgm2", "lf2_m", "lr2_m")
SYMBOLS = ("C̃_yf", "C̃_yr", "C̃_xf", "C̃_xr", "I_z1", "I_z2", "L_f2", "L_r2")


def commands() -> dict[str, list[str]]:
    """The ``uarr`` argv of each step (the README's code block, then the validations its prose cites)."""
    a, b, ident = f"{WORK}/drive_a.mcap", f"{WORK}/drive_b.mcap", f"{WORK}/identified.toml"
    rec = ["record-drive", "--scenario", "commissioning_drive", "--params", TRUTH]
    fit = ["--start", "fit"]
    return {
        "record_a": [*rec, "--out", a],
        "record_b": [*rec, "--seed", "902", "--out", b],
        "identify": ["identify", a, "--out", ident],
        "validate": ["validate", b, "--params", ident, "--out", f"{WORK}/validation"],
        "validate_truth": ["validate", b, "--params", TRUTH, "--out", f"{WORK}/validation_truth"],
        "validate_truth_fit": ["validate", b, "--params", TRUTH, *fit, "--out", f"{WORK}/validation_truth_fit"],
        "validate_fit": ["validate", b, "--params", ident, *fit, "--out", f"{WORK}/validation_fit"],
        "validate_shipped": ["validate", b, "--params", SHIPPED, "--out", f"{WORK}/validation_shipped"],
    }


def small_run_commands() -> dict[str, list[str]]:
    """The marked test's run (services/identify/test_cli.py, test_identification_recovers_...): its argv."""
    w = f"{WORK}/small"
    budget = ["--pop", "16", "--gen", "3", "--seed", "3", "--quiet", "--workers", "2"]
    rec = ["record-drive", "--scenario", f"{w}/commissioning_drive.toml", "--params", f"{w}/truth.toml"]
    return {
        "record": [*rec, "--seed", "11", "--out", f"{w}/drive.mcap"],
        "record_other": [*rec, "--seed", "12", "--out", f"{w}/other.mcap"],
        "identify": ["identify", f"{w}/drive.mcap", "--out", f"{w}/identified.toml", *budget],
    }


def write_small_run_inputs() -> None:
    """The marked test's inputs: the eight parameters x FACTORS (its truth file) and the jitter-free drive."""
    from uarr.shared.model.dynamics import nominal_q
    from uarr.shared.model.params import default_params
    from uarr.shared.scenarios import SCENARIO_DIR

    folder = ROOT / WORK / "small"
    folder.mkdir(parents=True, exist_ok=True)
    factors = (1.3, 0.7, 0.7, 1.3, 1.3, 0.7, 0.7, 0.7)
    q = nominal_q(default_params()) * factors
    lines = ["# the eight parameters perturbed by +-30 %"]
    for section, names in (("tyre", Q_NAMES[:4]), ("body", Q_NAMES[4:])):
        lines.append(f"[{section}]")
        lines += [f"{n} = {float(q[Q_NAMES.index(n)])!r}" for n in names]
    (folder / "truth.toml").write_text("\n".join(lines) + "\n")
    (folder / "commissioning_drive.toml").write_text(
        (SCENARIO_DIR / "commissioning_drive.toml").read_text()
        + "\n[actuation]\ncommand_latency_s = 0.04\ncommand_jitter_s = 0.0\n"
    )


def run_uarr(name: str, argv: list[str], walls: dict[str, float]) -> None:
    from uarr.deploy.cli import main as uarr_main

    print("uarr " + " ".join(argv), flush=True)
    t0 = time.monotonic()
    rc = uarr_main(argv)
    walls[name] = round(time.monotonic() - t0, 1)
    if rc != 0:
        raise SystemExit(f"{name}: uarr exited {rc}")


def truth_values() -> dict[str, float]:
    """The eight true values: roller_pm30.toml (an override file of the shipped parameters)."""
    from uarr.shared.model.paramfile import Q_SECTIONS

    doc = tomllib.loads((ROOT / TRUTH).read_text())
    return {n: float(doc[Q_SECTIONS[n]][n]) for n in Q_NAMES}


def drive_facts(path: str) -> dict[str, float]:
    """Duration, the drum's distance (truth channel), the joint encoder's mean at rest vs the true articulation."""
    import numpy as np

    from uarr.services.identify.cli import load_drives
    from uarr.services.recorder.mcapio import Recorded, read_messages
    from uarr.shared.model.dynamics import IPX
    from uarr.shared.topics import Keys

    keys = Keys()
    d = load_drives([str(ROOT / path)], keys=keys)[0]
    truth = [r.message for r in read_messages(ROOT / path, keys=[keys.truth]) if isinstance(r, Recorded)]
    x = np.array([[t.x[IPX["x_m"]], t.x[IPX["y_m"]], t.x[IPX["delta_rad"]]] for t in truth])  # type: ignore[attr-defined]
    stamps = np.array([t.stamp_ns for t in truth])
    at_rest = (stamps > d.t0_ns) & (stamps < d.t0_ns + round((d.rest_s - d.tick_s) * 1e9))
    true_delta = float(x[at_rest, 2].mean())
    return {
        "duration_s": d.duration_s,
        "distance_m": float(np.hypot(*np.diff(x[:, :2], axis=0).T).sum()),
        "ins_samples": int(d.t_ins_s.size),
        "rest_s": d.rest_s,
        "start_delta_deg": math.degrees(d.start_delta_rad),
        "true_delta_at_rest_deg": math.degrees(true_delta),
        "encoder_error_at_rest_deg": math.degrees(d.start_delta_rad - true_delta),
    }


def identifiability(mu_variation: float, walls: dict[str, float]) -> dict[str, Any]:
    argv = [sys.executable, "bench/identifiability.py"]
    if mu_variation:
        argv += ["--mu-variation", repr(mu_variation)]
    print(" ".join(argv[1:]), flush=True)
    t0 = time.monotonic()
    out = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, check=False)
    walls[f"identifiability_{mu_variation}"] = round(time.monotonic() - t0, 1)
    (ROOT / WORK / f"identifiability_{mu_variation}.txt").write_text(out.stdout + out.stderr)
    if out.returncode != 0:
        raise SystemExit(f"bench/identifiability.py {argv[2:]} exited {out.returncode}:\n{out.stderr[-2000:]}")
    print("\n".join(out.stdout.strip().splitlines()[:-1]), flush=True)
    return json.loads(out.stdout.strip().splitlines()[-1])  # type: ignore[no-any-return]


def variants() -> dict[str, dict[str, Any]]:
    """bench/identifiability.py's drive variants (its VARIANTS: CommissioningProgramme fields)."""
    import dataclasses
    import importlib.util

    spec = importlib.util.spec_from_file_location("uarr_bench_identifiability", ROOT / "bench" / "identifiability.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return {k: dataclasses.asdict(v) for k, v in mod.VARIANTS.items()}


def run() -> dict[str, Any]:
    from uarr.services.identify.objectives import SIGMA_HEADING_RAD, SIGMA_POSITION_M

    os.chdir(ROOT)  # the command lines' paths are relative to the checkout, as in the README
    (ROOT / WORK).mkdir(parents=True, exist_ok=True)
    t_all = time.monotonic()
    walls: dict[str, float] = {}
    cmds = commands()
    for name, argv in cmds.items():
        run_uarr(name, argv, walls)
    report = json.loads((ROOT / WORK / "identified.json").read_text())
    validation = {
        name.removeprefix("validate").lstrip("_") or "identified": json.loads(
            (ROOT / argv[argv.index("--out") + 1] / "validation.json").read_text()
        )
        for name, argv in cmds.items()
        if name.startswith("validate")
    }
    write_small_run_inputs()
    small_cmds = small_run_commands()
    for name, argv in small_cmds.items():
        run_uarr(f"small_{name}", argv, walls)
    small_report = json.loads((ROOT / WORK / "small" / "identified.json").read_text())
    small_truth = tomllib.loads((ROOT / WORK / "small" / "truth.toml").read_text())
    small_truth_q = {n: float({**small_truth["tyre"], **small_truth["body"]}[n]) for n in Q_NAMES}
    ident = {f"{v}": identifiability(v, walls) for v in MU_VARIATIONS}
    walls["total"] = round(time.monotonic() - t_all, 1)
    return {
        "commands": {k: ["uarr", *v] for k, v in cmds.items()}
        | {f"small_{k}": ["uarr", *v] for k, v in small_cmds.items()}
        | {
            f"identifiability_{v}": ["python", "bench/identifiability.py"] + (["--mu-variation", repr(v)] if v else [])
            for v in MU_VARIATIONS
        },
        "truth_file": TRUTH,
        "truth": truth_values(),
        "ins_noise": {"position_m": SIGMA_POSITION_M, "heading_deg": math.degrees(SIGMA_HEADING_RAD)},
        "drives": {"drive_a": drive_facts(f"{WORK}/drive_a.mcap"), "drive_b": drive_facts(f"{WORK}/drive_b.mcap")},
        "identify": report,
        "validation": validation,
        "small_run": {
            "what": "services/identify/test_cli.py's marked test: jitter-free drive (seed 11), NSGA-II 16 x 3, seed 3",
            "truth": small_truth_q,
            "params": small_report["params"],
            "crlb_rel": small_report["crlb_rel"],
            "evaluations": small_report["evaluations"],
            "wall_s": small_report["wall_s"],
        },
        "identifiability": ident,
        "identifiability_variants": variants(),
        "wall_s": walls,
        "machine_dependent": [
            "wall_s",
            "identify.wall_s",
            "small_run.wall_s",
            "identifiability.*.wall_s",
        ],
        "cpu_count": os.cpu_count(),
    }


# --------------------------------------------------------------------------------------------------------
# the README's blocks (bench/readme_blocks.py): every figure and every comparison computed from the kept file;
# the paper's own numbers come from validation.json's "paper" (services/identify/validate.py: PAPER)
# --------------------------------------------------------------------------------------------------------

TOLERANCE = 0.10  # the tolerance services/identify/test_cli.py states and asserts (not a measurement)


def _minus(text: str) -> str:
    return text.replace("-", "−")


def _signed(v: float, digits: int = 1) -> str:
    return _minus(f"{v:+.{digits}f}")


def _value(name: str, v: float) -> str:
    """A parameter as the README's table shows it: stiffnesses 4 figures, inertias in kg m² with a thousands
    space, lengths to 0.1 mm."""
    if name.startswith("iz_"):
        return f"{v:,.0f}".replace(",", " ")
    if name.startswith("c"):
        return f"{v:.3f}" if v < 10 else f"{v:.2f}"
    return f"{v:.4f}"


def _truth(name: str, v: float) -> str:
    return f"{v:,.0f}".replace(",", " ") if name.startswith("iz_") else f"{v:g}"


def _pct(rel: float, *, small: int = 2) -> str:
    """A relative figure in per cent: 2 significant figures below 10 %, whole per cent above."""
    p = 100 * rel
    return f"{p:.0f} %" if p >= 10 else (f"{p:.1f} %" if p >= 1 else f"{p:.{small}f} %")


def _span(values: Sequence[float], digits: int = 1) -> str:
    lo, hi = min(values), max(values)
    return f"{lo:.{digits}f}" if round(lo, digits) == round(hi, digits) else f"{lo:.{digits}f}–{hi:.{digits}f}"


def _row(label: str, cells: Sequence[str]) -> str:
    return (f"| {label} | " if label else "| | ") + " | ".join(cells) + " |"


def _vec(d: Mapping[str, float]) -> list[float]:
    return [float(d[n]) for n in Q_NAMES]


def _errors(fig: Mapping[str, Any]) -> list[float]:
    """Relative errors of the identified parameters against the truth."""
    truth, ident = _vec(fig["truth"]), _vec(fig["identify"]["params"])
    return [q / t - 1.0 for q, t in zip(ident, truth, strict=True)]


def _cos(a: Sequence[float], b: Sequence[float]) -> float:
    dot = sum(x * y for x, y in zip(a, b, strict=True))
    return dot / math.sqrt(sum(x * x for x in a) * sum(y * y for y in b))


def _ratios(fig: Mapping[str, Any]) -> list[float]:
    """|ln error| / CRLB of each identified parameter: how many of its own σ it is off."""
    crlb = _vec(fig["identify"]["crlb_rel"])
    return [abs(math.log1p(e)) / c for e, c in zip(_errors(fig), crlb, strict=True)]


NOISE_SIGMAS = 3.0  # errors within this many Cramér–Rao σ are called a noise realisation


def readme_result(fig: Mapping[str, Any]) -> str:
    """The "Result" paragraph, the truth / identified / error / CRLB table and the validation paragraph."""
    rep = fig["identify"]
    truth, ident, crlb = _vec(fig["truth"]), _vec(rep["params"]), _vec(rep["crlb_rel"])
    base, choice = _vec(rep["base"]), _vec(rep["choice"]["params"])
    err = _errors(fig)
    off = max(abs(t / b - 1.0) for t, b in zip(truth, base, strict=True))
    choice_err = [abs(c / t - 1.0) for c, t in zip(choice, truth, strict=True)]
    n_nsga, n_all = int(rep["nsga2"]["evaluations"]), int(rep["evaluations"])
    small = fig["small_run"]
    small_err = [abs(q / t - 1.0) for q, t in zip(_vec(small["params"]), _vec(small["truth"]), strict=True)]
    within = max(abs(e) for e in err)
    verdict = "" if within <= TOLERANCE else ": **not met** on this drive"
    lines = [
        f"**Result** (the commands above; wall times on a {fig['cpu_count']}-core machine shared with other jobs): "
        f"{n_all} replays ({n_nsga} NSGA-II, whose choice from the first front was "
        f"{_span([100 * e for e in choice_err], 0)} % off; {n_all - n_nsga - 1} for "
        f"{int(rep['refinement']['nfev'])} least-squares steps; 1 final), {rep['wall_s']:.0f} s. Every parameter "
        f"within **{100 * within:.1f} %** (tolerance stated and tested: {100 * TOLERANCE:.0f} %{verdict}; the "
        f"marked test, a {_small_budget(fig)} NSGA-II on a jitter-free drive, seed {_small_seed(fig)}, gets ≤ "
        f"{100 * max(small_err):.1f} % in {small['wall_s']:.0f} s):",
        "",
        _row("", SYMBOLS),
        "|---|" + "---|" * len(SYMBOLS),
        _row(f"truth (±{100 * off:.0f} %)", [_truth(n, v) for n, v in zip(Q_NAMES, truth, strict=True)]),
        _row("identified", [_value(n, v) for n, v in zip(Q_NAMES, ident, strict=True)]),
        _row("error", [f"{_signed(100 * e)} %" for e in err]),
        _row("CRLB (1σ)", [_pct(c) for c in crlb]),
        "",
    ]
    ln_err = [math.log1p(e) for e in err]
    sig = _ratios(fig)
    uniform = fig["identifiability"]["0.0"]
    weak = _vec(uniform["shipped_weakest_direction"])
    cos = abs(_cos(ln_err, weak))
    gap = max(abs(p - e) for p, e in zip(_vec(uniform["shipped"]["linearised_error_rel"]), ln_err, strict=True))
    if max(sig) <= NOISE_SIGMAS:
        errors = (
            f"The errors are one noise realisation ({_span(sig)} σ each), along the weakest direction (cosine "
            f"{cos:.2f} with it)"
        )
    else:
        errors = (
            f"The errors are {_span(sig)} σ each, beyond the noise ({NOISE_SIGMAS:.0f} σ): a model error, not a noise "
            f"realisation (cosine {cos:.2f} with the weakest direction)"
        )
    predicts = (
        f"`bench/identifiability.py` predicts them as the linearised maximum-likelihood error of this drive to "
        f"within {100 * gap:.1f} points"
        if gap <= 0.02
        else f"`bench/identifiability.py`'s linearised maximum-likelihood error of this drive misses them by up to "
        f"{100 * gap:.0f} points"
    )
    f, noise = rep["objectives_final"], fig["ins_noise"]
    v = fig["validation"]
    vi, vt, vtf, vf, vs = v["identified"], v["truth"], v["truth_fit"], v["fit"], v["shipped"]
    paper = vi["paper"]

    def pair(key: str) -> str:
        return " / ".join(f"{100 * x:.2f}" for x in paper[key]) + " %"

    lines.append(
        f"{errors}; {predicts}. Residual {100 * math.sqrt(f['J1_m2']):.2f} cm, {100 * math.sqrt(f['J2_m2']):.2f} cm, "
        f"{math.degrees(math.sqrt(f['J3_rad2'])):.3f}° (the INS noise: {100 * noise['position_m']:.0f} cm, "
        f"{noise['heading_deg']:.1f}°). **Validation** on drive_b (other noise), start as measured: correlation of "
        f"yaw angle {100 * vi['corr_yaw']:.3f} %, yaw rate {100 * vi['corr_yaw_rate']:.3f} %, lateral Y "
        f"{100 * vi['corr_lateral']:.3f} %, longitudinal X {100 * vi['corr_longitudinal']:.3f} % (the paper's, on "
        f"its two roads: yaw {pair('yaw')}, lateral {pair('lateral')}, longitudinal {pair('longitudinal')}); RMS "
        f"{100 * vi['rms_position_m']:.1f} cm, {vi['rms_yaw_deg']:.2f}°, {vi['rms_yaw_rate_dps']:.2f} °/s — the true "
        f"parameters give {100 * vt['rms_position_m']:.1f} cm from the same start; with the start fitted, the "
        f"identified ones {100 * vf['rms_position_m']:.1f} cm / {vf['rms_yaw_deg']:.2f}°, the true ones "
        f"{100 * vtf['rms_position_m']:.1f} cm / {vtf['rms_yaw_deg']:.2f}°. The correlation is a weak test: the "
        f"shipped defaults, {100 * off:.0f} % off, still correlate at {100 * vs['corr_yaw']:.2f} / "
        f"{100 * vs['corr_yaw_rate']:.2f} / {100 * vs['corr_lateral']:.2f} % (yaw angle, yaw rate, lateral Y; "
        f"longitudinal X {_signed(100 * vs['corr_longitudinal'], 0)} %) while missing by "
        f"{vs['rms_position_m']:.0f} m RMS."
    )
    return "\n".join(lines)


def _small_seed(fig: Mapping[str, Any]) -> str:
    argv = fig["commands"]["small_record"]
    return str(argv[argv.index("--seed") + 1])


def _small_budget(fig: Mapping[str, Any]) -> str:
    argv = fig["commands"]["small_identify"]
    return f"{argv[argv.index('--pop') + 1]} × {argv[argv.index('--gen') + 1]}"


def _variant_label(name: str, prog: Mapping[str, Any]) -> str:
    circles = len(prog["circles"])
    if name == "shipped":
        return f"shipped ({'both circles' if circles == 2 else f'{circles} circles'} + steps)"
    if name == "steps":
        return f"{prog['steps']} steps only"
    return {"straight": "straight only", "circle_left": "left circle only"}.get(name, name)


def _cell(rel: float) -> str:
    """A Cramér–Rao σ in the manoeuvre table: '—' from 1000 % (not identified)."""
    return "—" if rel >= 10 else _pct(rel, small=1)


CORRELATED = 0.97  # |r| at which the analysis names a group of parameters that trade against each other


def _groups(corr: Sequence[Sequence[float]], threshold: float) -> list[list[int]]:
    """Connected groups of parameters with |r| >= threshold (more than one member)."""
    n = len(corr)
    seen: set[int] = set()
    out = []
    for i in range(n):
        if i in seen:
            continue
        group, todo = [], [i]
        while todo:
            k = todo.pop()
            if k in seen:
                continue
            seen.add(k)
            group.append(k)
            todo += [j for j in range(n) if j not in seen and abs(corr[k][j]) >= threshold]
        if len(group) > 1:
            out.append(sorted(group))
    return out


def readme_identifiability(fig: Mapping[str, Any]) -> str:
    """The "Which manoeuvre identifies what" paragraph, its table and the analysis below it."""
    ident = fig["identifiability"]["0.0"]
    progs = fig["identifiability_variants"]
    lines = [
        "**Which manoeuvre identifies what** (`bench/identifiability.py`: Cramér–Rao σ with all eight free, from "
        "the Fisher information of J1–J3 at the truth; one drive per variant, starting at rest; —: σ ≥ 1000 %):",
        "",
        "| drive | s | " + " | ".join(SYMBOLS) + " |",
        "|---|---|" + "---|" * len(SYMBOLS),
    ]
    for name, prog in progs.items():
        row = ident[name]
        cells = [f"{row['duration_s']:.0f}", *(_cell(c) for c in _vec(row["crlb_rel"]))]
        lines.append(_row(_variant_label(name, prog), cells))
    lines.append("")
    straight, circle, steps, shipped = (ident[n] for n in ("straight", "circle_left", "steps", "shipped"))
    st_cond, st_crlb = _vec(straight["conditional_rel"]), _vec(straight["crlb_rel"])
    st_best = min(range(len(Q_NAMES)), key=lambda i: st_cond[i])
    circle_crlb, steps_crlb, shipped_crlb = (_vec(r["crlb_rel"]) for r in (circle, steps, shipped))
    steps_worst = max(range(len(Q_NAMES)), key=lambda i: steps_crlb[i])
    ratio = sorted(c / s for c, s in zip(circle_crlb, shipped_crlb, strict=True))
    median_ratio = 0.5 * (ratio[len(ratio) // 2 - 1] + ratio[len(ratio) // 2])
    turning_cond = max(max(_vec(ident[n]["conditional_rel"])) for n in progs if n != "straight")
    corr = ident["shipped_corr"]
    r_max = max(abs(corr[i][j]) for i in range(len(Q_NAMES)) for j in range(i + 1, len(Q_NAMES)))
    groups = " and ".join(", ".join(SYMBOLS[k] for k in g) for g in _groups(corr, CORRELATED))
    weak = _vec(ident["shipped_weakest_direction"])
    terms = [(w, s) for w, s in zip(weak, SYMBOLS, strict=True) if abs(w) >= 0.1]
    formula = " ".join(
        (("−" if w < 0 else "") if k == 0 else ("− " if w < 0 else "+ ")) + f"{abs(w):.2f} {s}"
        for k, (w, s) in enumerate(terms)
    )
    weak_sigma = 1.0 / math.sqrt(shipped["eig_min_max"][0])  # F's smallest eigenvalue, in ln q
    cos = abs(_cos([math.log1p(e) for e in _errors(fig)], weak))
    lie = "which is where this drive's errors lie" if cos >= 0.9 else "off which this drive's errors lie"
    lines.append(
        f"Straight driving identifies one combination only (F_zf C̃_xf + F_zr C̃_xr through the drive slip: "
        f"{_pct(st_cond[st_best])} for {SYMBOLS[st_best]} with the other seven known) and nothing else (σ ≥ "
        f"{100 * min(st_crlb):.0f} % with all eight free). One circle — steady cornering with its entry and exit — "
        f"already separates all eight (σ ≤ {_pct(max(circle_crlb), small=1)}); steps alone leave "
        f"{SYMBOLS[steps_worst]} at {_pct(steps_crlb[steps_worst], small=1)}; both circles and the steps divide the "
        f"one circle's bounds by {median_ratio:.1f} (median). With the other seven known, every parameter is pinned "
        f"to ≤ {_pct(turning_cond)} by any turning manoeuvre: what a drive must supply is *separation*, since the "
        f"eight are strongly correlated (|r| up to {r_max:.2f}; |r| ≥ {CORRELATED} within {groups}: they trade "
        f"against each other). The weakest direction (ln q, terms ≥ 0.1) is ≈ {formula} (σ {_pct(weak_sigma)}), "
        f"{lie} (cosine {cos:.2f})."
    )
    return "\n".join(lines)


def _ground_share(fig: Mapping[str, Any], variation: str) -> list[float]:
    """|linearised error| the adhesion field adds: the ``--mu-variation`` run minus the uniform one (the same
    seeds, so the same sensor noise and dead-time jitter: their part cancels, the ground's remains)."""
    ident = fig["identifiability"]
    uniform = _vec(ident["0.0"]["shipped"]["linearised_error_rel"])
    return [abs(a - b) for a, b in zip(_vec(ident[variation]["shipped"]["linearised_error_rel"]), uniform, strict=True)]


def readme_limits(fig: Mapping[str, Any]) -> str:
    """The "Ground variation" and the start-state bullets of "Not identifiable, and limits"."""
    e1 = _ground_share(fig, "0.01")
    order = sorted(range(len(Q_NAMES)), key=lambda i: e1[i])
    top, low, mid = order[-1], order[0], order[1:-1]
    e3, e5 = max(_ground_share(fig, "0.03")), max(_ground_share(fig, "0.05"))
    drive_a, drive_b = fig["drives"]["drive_a"], fig["drives"]["drive_b"]
    vt, vtf = fig["validation"]["truth"], fig["validation"]["truth_fit"]
    return "\n".join(
        [
            f"* **Ground variation**: eq 19 replays the drive open loop for {drive_a['distance_m']:.0f} m, so "
            "unmodelled adhesion changes accumulate. At 1 % μ variation (the adhesion field D2) the linearised error "
            f"it adds to this drive's estimate reaches {_pct(e1[top])} for {SYMBOLS[top]} and "
            f"{_span([100 * e1[i] for i in mid], 0)} % for the others ({SYMBOLS[low]} {_pct(e1[low], small=1)}); "
            f"at 3 % up to {_pct(e3)}, at 5 % up to {_pct(e5)} (`--mu-variation`, less the uniform pad's run: the "
            "same noise). The commissioning pad must be uniform to a fraction of a per cent, or several drives "
            "averaged; an output-error fit with process noise (a filter) is the remedy for real ground. Likewise the "
            "hydraulics and drive models must be right: they are not identified, and part of the inertias' "
            "information reaches J1–J3 through the orbitrol (the articulation yields to the load; a prototype driven "
            "by the measured articulation, since dropped, bounded I_z2 far more loosely than this drive's "
            f"{_pct(fig['identify']['crlb_rel']['iz_rear_kgm2'])}).",
            "* The heading of the start and the start articulation are estimated with the parameters (above); with "
            f"the true parameters the validation's measured start leaves {100 * vt['rms_position_m']:.0f} cm RMS over "
            f"{drive_b['distance_m']:.0f} m and the fitted one {100 * vtf['rms_position_m']:.1f} cm: the difference "
            f"is the start, the joint encoder's mean at rest {abs(drive_b['encoder_error_at_rest_deg']):.4f}° off "
            "the true articulation.",
        ]
    )


def readme_text(fig: Mapping[str, Any]) -> str:
    """All three blocks, as one text (for a look at them together)."""
    return "\n\n".join([readme_result(fig), readme_identifiability(fig), readme_limits(fig)])


def main() -> int:
    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args()
    fig = run()
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(fig, indent=1) + "\n")
    print()
    print(readme_text(fig))
    print(f"\nwall times [s] (machine-dependent): {fig['wall_s']}; kept {RESULTS.relative_to(ROOT)}")
    print(json.dumps(fig))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
