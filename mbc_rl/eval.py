"""The paper's two simulation protocols, with its numbers beside ours (Markdown table + JSON).

    python -m mbc_rl.eval --protocol tough [--checkpoint PATH | --run NAME | --random-init] [--device cuda]
    python -m mbc_rl.eval --protocol perception-failure [--num-envs 1048] [--steps 1000] [--out out/eval]
    python -m mbc_rl.eval --protocol perception-failure --methods all [--checkpoints rma=PATH ...]   # the comparison

tough ("Success Rates in Tough Terrains"): gap 0.35 .. 0.65 m, pit 0.30 .. 0.55 m, pillars (0.4, 1.6) .. (0.7, 1.3);
`--trials` (4) trials of `--envs-per-trial` (100) robots, all run at once (robot i is in trial i % trials); the
result is the mean of the trial success rates. Perception on. Success: gap / pit: the base gets `CLEARANCE` past the
far edge of the last gap (pit) between the spawn platform and the tile rim before any fall (roll or pitch > 1.3) or
simulator reset, within `--steps` (500, 10 s); pillars: the base reaches the tile edge (the end of the pillar belt)
with no body (base or head) contact, fall or reset on the way.

perception-failure (the comparison table): height map zero from the first step, x command 1 m/s, `--num-envs`
(1048) robots, `--steps` (1000); stairs width 0.31 m, height 0.13 m, up and down; discrete, max height 0.15 m.
Failure: roll or pitch > 1.3, stuck (< 0.1 m of x progress over 2 s), or a simulator reset (mbc_rl/metrics.py).
Success: no failure in the run. MXD: mean x displacement up to each robot's first failure (20 m at exactly the commanded
1 m/s; it is not capped, so a robot faster than its command reads more).

--methods (all, or names from mbc_rl/methods.py): the perception-failure protocol for each method with a checkpoint
(--checkpoints NAME=PATH, else resources/policies/<method>/, mbc: go2_mbc/stage2.pt), one row each beside the paper's
row, "not trained" where none is found: methods_perception_failure.md / .json in --out (scripts/write_results.py
--methods-table takes the .md).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shlex
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from configs import terrain as layouts
from configs.overrides import parse_set_args
from configs.methods import BUDGET
from mbc_rl import metrics
from mbc_rl.card import card_name
from mbc_rl.checkpoint import load_checkpoint
from mbc_rl.controller import Controller, add_controller_args, controller_from_args, load_controller
from mbc_rl.methods import METHODS, get_method
from mbc_rl.rollout import COMMAND_X, make_protocol_env, rollout

CLEARANCE = 0.4  # m past an obstacle's far edge: Go2's hips sit 0.19 m from the base centre, so all feet are across

# Table "Success Rates in Tough Terrains" (percent)
PAPER_TOUGH = {
    "gap": [(0.35, 99.3), (0.45, 98.3), (0.55, 91.3), (0.65, 44.3)],
    "pit": [(0.30, 97.6), (0.40, 97.6), (0.50, 85.0), (0.55, 49.3)],
    "pillars": [((0.4, 1.6), 86.7), ((0.5, 1.5), 80.4), ((0.6, 1.4), 65.0), ((0.7, 1.3), 60.7)],
}
# The comparison table: up, down, discrete success (percent), stair MXD, discrete MXD (m)
PAPER_COMPARISON = {
    "Ours": (97, 100, 90, 19.97, 17.04),
    "Ours w/o Regularizer": (87, 100, 90, 16.42, 14.99),
    "RMA": (0, 100, 81, 8.2, 12.38),
    "MLith": (0, 100, 84, 9.4, 14.61),
    "Dual-History": (0, 100, 82, 10.9, 13.77),
    "Baseline": (0, 100, 76, 7.8, 11.53),
}
COMPARISON_COLUMNS = ("Up Stair Success", "Down Stair Success", "Discrete Success", "Stair MXD", "Discrete MXD")
FAILURE_LAYOUTS = {
    "up": lambda: layouts.stairs(width=0.31, height=0.13, direction="up"),
    "down": lambda: layouts.stairs(width=0.31, height=0.13, direction="down"),
    "discrete": lambda: layouts.discrete(max_height=0.15),
}


@dataclass
class EvalSetup:
    task: str
    device: str
    controller: Controller
    overrides: dict


# --- tough terrains -------------------------------------------------------------------------------------------------
def tough_layout(kind: str, level) -> object:
    if kind == "gap":
        return layouts.gap(level)
    if kind == "pit":
        return layouts.pit(level)
    return layouts.pillars(*level)


def tough_target(kind: str, terrain) -> float:
    """x from the tile centre the base must reach (the tile's parameters as generated)."""
    tile = terrain.tile(0, 0)
    if kind == "gap":
        return gap_crossed_x(terrain, ring=-1)
    if kind == "pit":
        return tile.params["outer"] + CLEARANCE
    return terrain.cfg.tile_size / 2  # the tile edge: past the last pillar of the spawn tile's belt


def gap_crossed_x(terrain, ring: int) -> float:
    """x the base must reach to be across the spawn tile's gap `ring` (-1: the last, the protocol's target; 0: the
    first alone, the paper's "crossing the obstacle" read as one gap)."""
    tile = terrain.tile(0, 0)
    return tile.params["rings"][ring] + tile.params["width"] + CLEARANCE


def row_name(kind: str, level) -> str:
    """A setting as `--rows` names it: gap:0.35, pit:0.3, pillars:0.5/1.5."""
    return f"{kind}:{'/'.join(f'{v:g}' for v in level) if kind == 'pillars' else f'{level:g}'}"


def pick_rows(names: list[str] | None) -> set[str]:
    """The settings `--rows` names (all twelve when None); an unknown name stops with the valid ones."""
    valid = [row_name(kind, level) for kind, levels in PAPER_TOUGH.items() for level, _ in levels]
    if names is None:
        return set(valid)
    unknown = [n for n in names if n not in valid]
    if unknown or not names:
        raise SystemExit(f"[eval] --rows {','.join(names)}: unknown {unknown or 'none given'}; "
                         f"valid: {','.join(valid)}")
    return set(names)


def run_tough(setup: EvalSetup, trials: int = 4, envs_per_trial: int = 100, steps: int = 500,
              row_names: list[str] | None = None) -> dict:
    """The twelve settings, or `row_names` alone (a spot check: the table shows the others as not run)."""
    rows, wanted = {}, pick_rows(row_names)
    for kind, levels in PAPER_TOUGH.items():
        for level, paper in levels:
            if row_name(kind, level) not in wanted:
                continue
            start = time.time()
            env = make_protocol_env(setup.task, trials * envs_per_trial, setup.device, tough_layout(kind, level),
                                    steps, overrides=setup.overrides)
            traj = rollout(env, setup.controller, steps)
            target, x = tough_target(kind, env.terrain), traj.x - traj.origin[:, 0]
            outcome = metrics.tough_outcome(x, target, traj.roll, traj.pitch, traj.reset,
                                            collision=traj.collision if kind == "pillars" else None)
            rates = metrics.trial_rates(outcome == 0, trials)
            counts = torch.bincount(outcome, minlength=len(metrics.TOUGH_OUTCOMES)).tolist()
            rows[f"{kind} {level}"] = {
                "terrain": kind, "level": level, "target_x_m": target,
                "success_rate": rates.mean().item(), "trial_rates": rates.tolist(),
                "trial_std": rates.std().item() if trials > 1 else 0.0, "paper_success_rate": paper / 100.0,
                "faults": int(traj.reset.any(dim=0).sum().item()), "seconds": time.time() - start,
                "outcomes": dict(zip(metrics.TOUGH_OUTCOMES, counts)),  # robots per outcome: why the rest failed
            }
            if kind == "gap":  # where the robots are lost: at the first gap, or at a later one
                first = metrics.tough_success(x, gap_crossed_x(env.terrain, ring=0), traj.roll, traj.pitch, traj.reset)
                rows[f"{kind} {level}"]["first_gap_rate"] = metrics.trial_rates(first, trials).mean().item()
            print(f"[eval] tough {kind} {level}: {100 * rows[f'{kind} {level}']['success_rate']:.1f} % "
                  f"(paper {paper} %)", flush=True)
            del env
    return {"protocol": "tough", "trials": trials, "envs_per_trial": envs_per_trial, "steps": steps,
            "clearance_m": CLEARANCE, "rows": rows}


def tough_markdown(result: dict) -> str:
    cells = {}
    for row in result["rows"].values():
        level = tuple(row["level"]) if row["terrain"] == "pillars" else row["level"]  # a JSON list read back
        ours = f"{100 * row['success_rate']:.1f} % (sd {100 * row['trial_std']:.1f})"
        cells.setdefault(row["terrain"], {})[level] = ours
    label = {"gap": lambda v: f"{v:.2f} m", "pit": lambda v: f"{v:.2f} m",
             "pillars": lambda v: f"size {v[0]}, distance {v[1]}"}
    lines = ["| Gap | ours | paper | Pit | ours | paper | Pillar | ours | paper |", "|---" * 9 + "|"]
    for i in range(4):
        parts = []
        for kind in ("gap", "pit", "pillars"):
            level, paper = PAPER_TOUGH[kind][i]
            ours = cells.get(kind, {}).get(tuple(level) if kind == "pillars" else level, "not run")
            parts += [label[kind](level), ours, f"{paper:.1f} %"]
        lines.append("| " + " | ".join(parts) + " |")
    return "\n".join(lines)


# --- perception failure ---------------------------------------------------------------------------------------------
def first_flight_end(terrain) -> float:
    """x from the tile centre where the spawn tile's first flight of stairs ends (platform edge + steps x tread)."""
    params = terrain.tile(0, 0).params
    return terrain.cfg.platform_size / 2 + params["num_steps"] * params["step_width"]


def run_perception_failure(setup: EvalSetup, num_envs: int = 1048, steps: int = 1000,
                           layout_names: list[str] | None = None) -> dict:
    """The comparison protocol on every layout, or on `layout_names` alone (then no comparison row: it needs all)."""
    names = list(FAILURE_LAYOUTS) if layout_names is None else layout_names
    unknown = [n for n in names if n not in FAILURE_LAYOUTS]
    if unknown or not names:
        raise SystemExit(f"[eval] --layouts {','.join(names)}: unknown {unknown or 'none given'}; "
                         f"valid: {','.join(FAILURE_LAYOUTS)}")
    out = {}
    for name in names:
        layout = FAILURE_LAYOUTS[name]
        start = time.time()
        env = make_protocol_env(setup.task, num_envs, setup.device, layout(), steps, drop_step=0,
                                overrides=setup.overrides)
        traj = rollout(env, setup.controller, steps, drop_step=0)
        m = metrics.perception_failure_metrics(traj.x, traj.roll, traj.pitch, traj.reset, traj.dt)
        causes = torch.bincount(m["cause"], minlength=len(metrics.FAILURE_CAUSES)).tolist()
        wins = int(m["success"].sum().item())
        row = {"success_rate": m["success"].float().mean().item(), "mxd_m": m["x_displacement"].mean().item(),
               "success_ci95": list(metrics.wilson_interval(wins, num_envs)),
               "failures": dict(zip(metrics.FAILURE_CAUSES[1:], causes[1:])),
               "map_max_abs": traj.heightmap_absmax.max().item(), "seconds": time.time() - start}
        if name in ("up", "down"):
            end = first_flight_end(env.terrain) + CLEARANCE
            progress = traj.x - traj.origin[:, 0]
            row["first_flight_success_rate"] = metrics.reached_before_failure(
                progress, end, m["fail_step"]).float().mean().item()
        out[name] = row
        print(f"[eval] perception failure, {name}: success {100 * row['success_rate']:.1f} %, "
              f"MXD {row['mxd_m']:.2f} m", flush=True)
        del env
    return {"protocol": "perception-failure", "num_envs": num_envs, "steps": steps, "command_x": COMMAND_X,
            "best_mxd_m": COMMAND_X * steps * traj.dt, "layouts": out, "ours": comparison_row(out),
            "paper": {k: dict(zip(COMPARISON_COLUMNS, v)) for k, v in PAPER_COMPARISON.items()}}


def comparison_row(out: dict) -> dict | None:
    """The paper's Table 2 row from the three layouts' results; None while one is missing."""
    if set(out) != set(FAILURE_LAYOUTS):
        return None
    return dict(zip(COMPARISON_COLUMNS, (
        out["up"]["success_rate"] * 100, out["down"]["success_rate"] * 100, out["discrete"]["success_rate"] * 100,
        (out["up"]["mxd_m"] + out["down"]["mxd_m"]) / 2, out["discrete"]["mxd_m"])))


# the settings that make `--layouts` parts one run: the same file, robots, steps, seed, env and card
JOIN_KEYS = ("checkpoint_sha256", "controller", "num_envs", "steps", "seed", "overrides", "device", "card")


def join_parts(paths: list[Path]) -> dict:
    """`--layouts` runs of one controller at one setting, as the whole protocol's result (comparison row included)."""
    parts = [json.loads(Path(p).read_text()) for p in paths]
    for key in JOIN_KEYS:
        values = {json.dumps(part.get(key), sort_keys=True) for part in parts}
        if len(values) > 1:
            raise SystemExit(f"[eval] --join: the parts differ in {key} ({', '.join(sorted(values))}): join only "
                             f"--layouts runs of one file at one setting (fix: rerun the odd part with the others' flags)")
    layouts: dict = {}
    for path, part in zip(paths, parts):
        if part.get("protocol") != "perception-failure" or set(part["layouts"]) & set(layouts):
            raise SystemExit(f"[eval] --join: {path} is not a perception-failure part, or repeats a layout "
                             f"({', '.join(part.get('layouts', {}))}); give each layout once")
        layouts.update(part["layouts"])
    if set(layouts) != set(FAILURE_LAYOUTS):
        raise SystemExit(f"[eval] --join: the parts hold {','.join(layouts)}; the comparison row needs "
                         f"{','.join(FAILURE_LAYOUTS)} (fix: run the missing layouts with --layouts)")
    # the parts' seconds add up (their compute, not the wall time if they ran side by side); each command is kept
    return {**parts[0], "layouts": {name: layouts[name] for name in FAILURE_LAYOUTS}, "ours": comparison_row(layouts),
            "seconds": sum(part["seconds"] for part in parts), "command": "\n    ".join(p["command"] for p in parts),
            "joined_from": [str(p) for p in paths]}


def perception_failure_markdown(result: dict) -> str:
    fmt = lambda v: (f"{v[0]:.0f} %", f"{v[1]:.0f} %", f"{v[2]:.0f} %", f"{v[3]:.2f}", f"{v[4]:.2f}")  # noqa: E731
    ours = ("| **ours** | " + " | ".join(fmt(list(result["ours"].values()))) + " |" if result["ours"] is not None
            else f"| **ours** | only {', '.join(result['layouts'])} run (`--layouts`): see below |")
    lines = ["| Method | " + " | ".join(COMPARISON_COLUMNS) + " |", "|---" * 6 + "|", ours]
    lines += [f"| paper: {name} | " + " | ".join(fmt(v)) + " |" for name, v in PAPER_COMPARISON.items()]
    n = result["num_envs"]
    lines += ["", f"| layout | success | 95 % interval ({n} robots) | MXD (m) | first flight | tilt | stuck | fault |",
              "|---" * 8 + "|"]
    for name, row in result["layouts"].items():
        flight = f"{100 * row['first_flight_success_rate']:.1f} %" if "first_flight_success_rate" in row else "-"
        lo, hi = metrics.wilson_interval(round(row["success_rate"] * n), n)  # from the rate: older JSON files too
        f = row["failures"]
        lines.append(f"| {name} | {100 * row['success_rate']:.1f} % | {100 * lo:.0f}-{100 * hi:.0f} % | "
                     f"{row['mxd_m']:.2f} | {flight} | {f['tilt']} | {f['stuck']} | {f['fault']} |")
    return "\n".join(lines)


# --- the comparison: every method under perception failure ----------------------------------------------------------
def method_checkpoints(names: list[str], given: dict[str, str]) -> dict[str, Path | None]:
    """Each method's checkpoint: --checkpoints NAME=PATH, else its shipped file, else None (not trained)."""
    unknown = sorted(set(given) - set(METHODS))
    if unknown:
        raise SystemExit(f"[eval] --checkpoints names unknown methods {unknown}; valid: {', '.join(METHODS)}")
    out = {}
    for name in names:
        path = Path(given[name]) if name in given else get_method(name).shipped_checkpoint()
        if name in given and not path.is_file():
            raise SystemExit(f"[eval] --checkpoints {name}={path}: no such file")
        out[name] = path if path.is_file() else None
    return out


def run_methods(names: list[str], checkpoints: dict[str, Path | None], task: str, device: str, overrides: dict,
                num_envs: int, steps: int) -> dict:
    """The perception-failure protocol per trained method (its env changes applied), None for the others."""
    rows = {}
    for name in names:
        path = checkpoints[name]
        if path is None:
            rows[name] = {"checkpoint": None, "paper_row": get_method(name).paper_row}
            print(f"[eval] {name}: not trained (no checkpoint)", flush=True)
            continue
        controller = load_controller(path, device, task)
        setup = EvalSetup(task, device, controller, {**controller.env_overrides, **overrides})
        print(f"[eval] {name}: {controller.source}", flush=True)
        result = run_perception_failure(setup, num_envs, steps)
        rows[name] = {"checkpoint": str(path), "paper_row": get_method(name).paper_row, "ours": result["ours"],
                      "layouts": result["layouts"], "controller": controller.source,
                      "iterations": load_checkpoint(path)["iter"]}  # how far it trained: rows differ in budget
    return {"protocol": "perception-failure", "num_envs": num_envs, "steps": steps, "methods": rows,
            "paper": {k: dict(zip(COMPARISON_COLUMNS, v)) for k, v in PAPER_COMPARISON.items()}}


def methods_markdown(result: dict) -> str:
    """The paper's comparison table, one row per method: ours (paper's) in every cell; "not trained" for ours
    where the method has no checkpoint, "-" for the paper where it has no row."""
    units = ("%", "%", "%", "m", "m")
    cell = lambda v, unit: "-" if v is None else (f"{v:.0f} %" if unit == "%" else f"{v:.2f}")  # noqa: E731
    lines = ["| Method | paper row | iterations | " + " | ".join(COMPARISON_COLUMNS) + " |", "|---" * 8 + "|"]
    for name, row in result["methods"].items():
        paper = PAPER_COMPARISON.get(row["paper_row"], (None,) * 5)
        ours = [row["ours"][c] for c in COMPARISON_COLUMNS] if row["checkpoint"] else [None] * 5
        cells = [f"{'not trained' if o is None else cell(o, u)} ({cell(p, u)})" for o, p, u in zip(ours, paper, units)]
        iterations = row.get("iterations", "?") if row["checkpoint"] else "-"  # "?": a JSON from before the column
        lines.append(f"| `{name}` | {row['paper_row'] or '-'} | {iterations} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main_methods(args: argparse.Namespace, argv: list[str] | None) -> dict:
    if args.protocol != "perception-failure":
        raise SystemExit("[eval] --methods runs the comparison table's protocol (fix: --protocol perception-failure)")
    if args.checkpoint or args.run or args.random_init:
        raise SystemExit("[eval] --methods finds each method's checkpoint: name them with --checkpoints NAME=PATH "
                         "instead of --checkpoint / --run / --random-init")
    names = list(METHODS) if args.methods == "all" else [n.strip() for n in args.methods.split(",")]
    try:
        [get_method(n) for n in names]
    except ValueError as error:
        raise SystemExit(f"[eval] --methods: {error}") from None
    given = parse_set_args(args.checkpoints)
    if torch.device(args.device).type == "cpu":
        torch.set_num_threads(1)  # torch's threads contend with Warp's CPU kernels (as controller_from_args)
    start = time.time()
    overrides = {"seed": args.seed, **parse_set_args(args.env_set)}
    result = run_methods(names, method_checkpoints(names, given), args.task, args.device, overrides, args.num_envs,
                         args.steps or 1000)
    command = shlex.join(["python", "-m", "mbc_rl.eval", *(sys.argv[1:] if argv is None else argv)])
    result.update(device=args.device, card=card_name(args.device), seed=args.seed, seconds=time.time() - start,
                  command=command)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = out / "methods_perception_failure"
    stem.with_suffix(".json").write_text(json.dumps(result, indent=2, default=str))
    table = methods_markdown(result)
    stem.with_suffix(".md").write_text(
        "# The comparison methods under perception failure (the paper's comparison table)\n\n"
        f"Each cell: ours (the paper's). {result['num_envs']} robots per layout, {result['steps']} steps, "
        f"{args.device} ({result['card']}), seed {args.seed}, {result['seconds']:.0f} s; the methods: "
        f"docs/DESIGN.md, \"The comparison methods\". iterations: the file's count (MBC and its ablations: stage 2's, "
        f"w/o pre-training's from a reset blind agent; a rival: its training's, of a "
        f"{BUDGET}-iteration budget; RMA: its phase 2's, {BUDGET // 2} a phase).\n\n{table}\n\n    {command}\n")
    print(table, flush=True)
    print(f"[eval] wrote {stem}.md and {stem}.json", flush=True)
    return result


# --- command line ---------------------------------------------------------------------------------------------------
def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--protocol", required=True, choices=("tough", "perception-failure"))
    p.add_argument("--task", default="go2_mbc")
    add_controller_args(p)
    p.add_argument("--device", default="cpu")
    p.add_argument("--num-envs", type=int, default=1048, help="perception-failure robots per layout")
    p.add_argument("--trials", type=int, default=4, help="tough: trials per setting")
    p.add_argument("--envs-per-trial", type=int, default=100, help="tough: robots per trial")
    p.add_argument("--steps", type=int, default=None, help="policy steps (default 500 tough, 1000 perception-failure)")
    p.add_argument("--out", default="out/eval")
    p.add_argument("--seed", type=int, default=0, help="env seed (terrain, randomization, noise)")
    p.add_argument("--set", dest="env_set", action="append", default=[], metavar="KEY=VALUE",
                   help="env config override, e.g. --set heightmap_noise.enabled=False (repeatable)")
    p.add_argument("--methods", default=None, metavar="all|NAME,NAME",
                   help="perception-failure: the comparison table of these methods (" + ", ".join(METHODS) + ")")
    p.add_argument("--layouts", type=lambda v: [n.strip() for n in v.split(",") if n.strip()], default=None,
                   metavar="NAME,NAME", help="perception-failure: run only these of " + ",".join(FAILURE_LAYOUTS)
                   + " (e.g. one layout at the paper's 1048 robots on the CPU; the comparison row needs all three)")
    p.add_argument("--rows", type=lambda v: [n.strip() for n in v.split(",") if n.strip()], default=None,
                   metavar="NAME,NAME", help="tough: run only these settings, e.g. gap:0.35,pit:0.3,pillars:0.5/1.5 "
                   "(a spot check on the CPU; RESULTS takes only the whole protocol)")
    p.add_argument("--join", nargs="+", type=Path, default=None, metavar="PART.json",
                   help="perception-failure: join --layouts runs of one file (e.g. three layouts run side by side) "
                   "into the whole protocol's JSON and page in --out; runs nothing")
    p.add_argument("--checkpoints", nargs="*", default=[], metavar="NAME=PATH",
                   help="with --methods: a method's checkpoint (default resources/policies/<method>/)")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    torch.manual_seed(args.seed)
    if args.join and (args.protocol != "perception-failure" or args.methods is not None or args.layouts):
        raise SystemExit("[eval] --join joins perception-failure parts of one controller (fix: --protocol "
                         "perception-failure, without --methods or --layouts)")
    if args.layouts is not None and (args.protocol != "perception-failure" or args.methods is not None):
        raise SystemExit("[eval] --layouts picks perception-failure layouts of one controller (fix: --protocol "
                         "perception-failure, without --methods)")
    if args.rows is not None and args.protocol != "tough":
        raise SystemExit("[eval] --rows picks tough settings (fix: --protocol tough, or --layouts for "
                         "perception-failure)")
    if args.methods is not None:
        return main_methods(args, argv)
    if args.join:
        return write_eval(join_parts(args.join), perception_failure_markdown, Path(args.out), args.protocol)
    controller = controller_from_args(args, "eval")
    sha = None if controller.path is None else hashlib.sha256(controller.path.read_bytes()).hexdigest()
    setup = EvalSetup(args.task, args.device, controller, {"seed": args.seed, **controller.env_overrides,
                                                           **parse_set_args(args.env_set)})
    print(f"[eval] {args.protocol} with {controller.source} on {args.device}", flush=True)
    start = time.time()
    if args.protocol == "tough":
        result = run_tough(setup, args.trials, args.envs_per_trial, args.steps or 500, args.rows)
    else:
        result = run_perception_failure(setup, args.num_envs, args.steps or 1000, args.layouts)
    command = shlex.join(["python", "-m", "mbc_rl.eval", *(sys.argv[1:] if argv is None else argv)])
    result.update(controller=controller.source, device=args.device, card=card_name(args.device), seed=args.seed,
                  overrides=setup.overrides, seconds=time.time() - start, command=command)
    if sha is not None:  # the file's bytes: a page built from this JSON can check it still shows that file
        result["checkpoint_sha256"] = sha
    return write_eval(result, tough_markdown if args.protocol == "tough" else perception_failure_markdown,
                      Path(args.out), args.protocol)


def write_eval(result: dict, markdown, out: Path, protocol: str) -> dict:
    """The result as eval_<protocol>.json and a Markdown page with the protocol's definitions."""
    out.mkdir(parents=True, exist_ok=True)
    stem = out / f"eval_{protocol.replace('-', '_')}"
    stem.with_suffix(".json").write_text(json.dumps(result, indent=2, default=str))
    table = markdown(result)
    header = (f"# {protocol} evaluation\n\nController: {result['controller']}. Device: {result['device']} "
              f"({result['card']}). Seed {result['seed']}. {result['seconds']:.0f} s.\n\n")
    stem.with_suffix(".md").write_text(header + table + "\n\n" + __doc__.split("\n\n", 2)[2])
    print(table, flush=True)
    print(f"[eval] wrote {stem}.md and {stem}.json", flush=True)
    return result


if __name__ == "__main__":
    main()
