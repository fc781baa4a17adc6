"""docs/RESULTS.md from the evaluation outputs: the paper's tables with our numbers beside them, the height-map drop
plays and the training curves, each with the command that made it (read from the JSON each tool writes).

    python -m mbc_rl.eval --protocol tough --device cuda --out out/eval              # on the GPU (device_train.sh EVAL=1)
    python -m mbc_rl.eval --protocol perception-failure --device cuda --out out/eval
    python play.py --drop-heightmap-at 5s --terrain stairs --out out/play_stairs    # on the CPU, as make demo
    python play.py --drop-heightmap-at 5s --terrain discrete --out out/play_discrete
    python scripts/write_results.py --eval out/eval --play out/play_stairs out/play_discrete \\
        --curves docs/figures/stage1_training.png docs/figures/stage2_training.png

--methods-table takes `mbc_rl.eval --protocol perception-failure --methods all`'s methods_perception_failure.md;
--blind-eval the --out dir of the same protocol run on stage1.pt (the blind agent alone, the agent that owns the
stairs in MBC).
`make results` runs all of it on the CPU for the shipped stage2.pt (POLICY=... picks another controller).
Each play's figure is copied next to RESULTS.md (figures/results_drop_<terrain>.png); curves are linked as given.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
from pathlib import Path

from mbc_rl.controller import BLIND_ONLY
from mbc_rl.eval import PAPER_TOUGH, perception_failure_markdown, tough_markdown
from mbc_rl.png import write_palette_png

MANIFEST = Path("resources/policies/go2_mbc/manifest.json")
SHIPPED = Path("resources/policies/go2_mbc/stage2.pt")


FIXES = {  # what makes each input, named in the error when it is missing
    "manifest": "ship the trained weights first: scripts/ship_policy.py",
    "tough evaluation": "python -m mbc_rl.eval --protocol tough --out <the --eval dir>",
    "perception-failure evaluation": "python -m mbc_rl.eval --protocol perception-failure --out <the --eval dir>",
    "play summary": "python play.py --drop-heightmap-at 5s --terrain stairs --out <the --play dir>",
    "blind-agent evaluation": "python -m mbc_rl.eval --protocol perception-failure --checkpoint "
                              "resources/policies/go2_mbc/stage1.pt --out <the --blind-eval dir>",
    "paper-scale evaluation": "python -m mbc_rl.eval --protocol perception-failure --device cuda --num-envs 1048 "
                              "(or --protocol tough --trials 4 --envs-per-trial 100), its JSON kept in docs/runs",
}


def read_json(path: Path, what: str) -> dict:
    if not path.is_file():
        raise SystemExit(f"[results] no {what} at {path} (fix: {FIXES[what]})")
    return json.loads(path.read_text())


def whole_tough(result: dict, path: Path) -> dict:
    """A `--rows` spot check is not the protocol: the page takes only all twelve settings."""
    if result.get("protocol") == "tough" and len(result["rows"]) != sum(len(v) for v in PAPER_TOUGH.values()):
        raise SystemExit(f"[results] {path} holds {len(result['rows'])} of the tough protocol's settings (a --rows "
                         f"spot check): rerun it without --rows (fix: {FIXES['tough evaluation']})")
    return result


def controller_section(manifest: dict) -> list[str]:
    lines = ["| stage | iterations | env steps | envs | card | date | commit | tau |", "|---" * 8 + "|"]
    for stage in ("stage1", "stage2"):
        if stage in manifest:
            m = manifest[stage]
            lines.append(f"| {stage[-1]} (`{m['file']}`) | {m['iterations']} | {m['env_steps']:,} | {m['num_envs']} | "
                         f"{m['card']} | {m['date']} | {m['git_commit']} | {m['tau']:.4f} |")
    return lines


def device(result: dict) -> str:
    """The device and, where the JSON names it, the processor: CPU numbers differ between CPU models."""
    return f"{result['device']} ({result['card']})" if result.get("card") else result["device"]


def eval_section(title: str, result: dict, table: str, level: str = "##") -> list[str]:
    return [f"{level} {title}", "", f"Controller: {result['controller']}. Device: {device(result)}, seed "
            f"{result['seed']}, {result['seconds']:.0f} s.", "", table, "",
            f"    {result.get('command', '(no command)')}", ""]


def paper_scale_section(paths: list[Path], shipped: Path = SHIPPED) -> list[str]:
    """Both protocols at the paper's robot counts (GPU runs whose JSON is kept in docs/runs), each checked to be of
    the shipped stage2.pt by its bytes: a re-shipped file makes the page refuse, not show the old file's numbers."""
    sha = hashlib.sha256(shipped.read_bytes()).hexdigest()
    lines = ["## At the paper's robot counts", "",
             "The protocols run on a GPU at the paper's numbers of robots (1048 per perception-failure layout, 4 trials "
             "x 100 robots per tough setting) on the shipped file; the other sections are `make results`' smaller CPU "
             "runs.", ""]
    for path in paths:
        result = whole_tough(read_json(path, "paper-scale evaluation"), path)
        if result.get("checkpoint_sha256") != sha:
            raise SystemExit(f"[results] {path} is an evaluation of another file than {shipped} (its bytes differ, or "
                             f"the JSON predates checkpoint_sha256): rerun it on the shipped file (fix: "
                             f"{FIXES['paper-scale evaluation']})")
        if result["protocol"] == "tough":
            title, table = "Tough terrains, perception on", tough_markdown(result)
        else:
            title, table = "Perception failure, height map zero", perception_failure_markdown(result)
        lines += eval_section(title, result, table, level="###")
    return lines


def blind_alone(play: dict) -> bool:
    """True for play.py --percep-off-after-drop (the ablation: the blind agent alone after the drop)."""
    return play.get("percep_after_drop") == "off"


def drop_cells(p: dict) -> str:
    """A drop play's falls before / after, walking shares before / after and x after the drop, as table cells."""
    return (f"{p['falls_before_drop']} / {p['falls_after_drop']} | "
            f"{100 * p['walking_forward_before_drop']:.0f} % of {p['robots']} | "
            f"{100 * p['walking_forward_after_drop']:.0f} % of {p['alive_at_drop']} | "
            f"{p['x_displacement_after_drop_m']:.2f}")


def play_section(plays: list[tuple[dict, str]]) -> list[str]:
    lines = ["## Height map dropped mid-run (play.py)", "",
             "| terrain | robots | drop at | acting after the drop | falls before / after the drop | "
             "walking forward before the drop (map on) | walking forward after the drop | x after the drop (m) | "
             "MXD (m) |", "|---" * 9 + "|"]
    for p, _ in plays:
        acting = "blind agent alone" if blind_alone(p) else "both agents"
        lines.append(f"| {p['terrain']} | {p['robots']} | {p['drop_time_s']:.1f} s | {acting} | {drop_cells(p)} | "
                     f"{p['mean_x_displacement_m']:.2f} |")
    lines.append("")
    for p, figure in plays:
        lines += [f"![{Path(figure).stem}]({figure})", "", f"    {p.get('command', '(no command)')}", ""]
    return lines


def rise_section(plays: list[dict]) -> list[str]:
    """Drop plays on stairs of several risers: where the climb, not the drop, sets the walking share."""
    lines = ["## Stairs: the walking share by riser height (play.py --stair-rise)", "",
             "Both agents, as in the table above; the protocol's riser is 0.13 m.", "",
             ("| riser (m) | robots | drop at | falls before / after the drop | walking forward before the drop (map on) | "
              "walking forward after the drop | x after the drop (m) |"), "|---" * 7 + "|"]
    plays = sorted(plays, key=lambda p: p["stair_rise_m"])
    for p in plays:
        lines.append(f"| {p['stair_rise_m']:.2f} | {p['robots']} | {p['drop_time_s']:.1f} s | {drop_cells(p)} |")
    return lines + [""] + [f"    {p.get('command', '(no command)')}" for p in plays] + [""]


def included_page(path: Path, what: str, fix: str) -> list[str]:
    """Another tool's Markdown page as a section of RESULTS.md: its '# ' title one level down."""
    if not path.is_file():
        raise SystemExit(f"[results] no {what} at {path} (fix: {fix})")
    table = path.read_text().splitlines()
    return ["#" + table[0], *table[1:], ""] if table and table[0].startswith("# ") else table


def write_results(eval_dir: Path, play_dirs: list[Path], curves: list[Path], out: Path,
                  manifest_path: Path = MANIFEST, rise_dirs: list[Path] = (), sim2sim: Path | None = None,
                  methods_table: Path | None = None, blind_eval: Path | None = None,
                  paper_scale: list[Path] = ()) -> str:
    manifest = read_json(manifest_path, "manifest")
    tough = whole_tough(read_json(eval_dir / "eval_tough.json", "tough evaluation"), eval_dir / "eval_tough.json")
    failure = read_json(eval_dir / "eval_perception_failure.json", "perception-failure evaluation")
    out.parent.mkdir(parents=True, exist_ok=True)
    (out.parent / "figures").mkdir(exist_ok=True)
    plays = []
    for play_dir in play_dirs:
        play = read_json(play_dir / "play.json", "play summary")
        figure = Path("figures") / f"results_drop_{play['terrain']}{'_blind_alone' if blind_alone(play) else ''}.png"
        write_palette_png(play_dir / "play.png", out.parent / figure)
        plays.append((play, figure.as_posix()))
    page_cpu = f" (this page: {failure['card']})" if failure.get("card") else ""
    lines = ["# Results: our reproduction of the MBC paper's simulation tables", "",
             "Generated by `scripts/write_results.py` from the JSON that each command below wrote; the paper's numbers "
             f"sit beside ours. A CPU run repeats on the machine that made it{page_cpu}; another CPU rounds "
             "differently and can differ by a robot or two (docs/DESIGN.md, \"Sim choices and faults\").", "",
             "## The controller (`resources/policies/go2_mbc/manifest.json`)", "",
             *controller_section(manifest), "", "## Training curves", ""]
    lines += [f"![{c.stem}]({os.path.relpath(c, out.parent)})" for c in curves] + [""]
    lines += eval_section('Tough terrains, perception on (table "Success Rates in Tough Terrains")', tough,
                          tough_markdown(tough))
    lines += eval_section("Perception failure: height map zero from the first step (the comparison table)", failure,
                          perception_failure_markdown(failure))
    if paper_scale:
        lines += paper_scale_section(list(paper_scale))
    if blind_eval is not None:  # the same protocol on stage1.pt: the blind agent that owns the stairs in MBC
        blind = read_json(blind_eval / "eval_perception_failure.json", "blind-agent evaluation")
        if BLIND_ONLY not in blind["controller"]:
            raise SystemExit(f"[results] {blind_eval} holds an evaluation of {blind['controller']}, not of a stage-1 "
                             f"checkpoint (fix: {FIXES['blind-agent evaluation']})")
        lines += eval_section("Perception failure, the stage-1 blind agent alone", blind,
                              perception_failure_markdown(blind))
    if plays:
        lines += play_section(plays)
    rises = [read_json(d / "play.json", "play summary") for d in rise_dirs]
    for d, p in zip(rise_dirs, rises):
        if p.get("stair_rise_m") is None or p.get("drop_time_s") is None or blind_alone(p):
            raise SystemExit(f"[results] {d}/play.json is not a both-agents stairs play with a drop (fix: python play.py "
                             "--terrain stairs --stair-rise M --drop-heightmap-at 5s --out DIR)")
    if rises:
        lines += rise_section(rises)
    if sim2sim is not None:  # mbc_rl.sim2sim.table's page: the exported controller in C MuJoCo
        lines += included_page(sim2sim, "sim-to-sim table", f"python -m mbc_rl.sim2sim.table ... --out {sim2sim}")
    if methods_table is not None:  # mbc_rl.eval --methods' page: every method under perception failure
        lines += included_page(methods_table, "methods table", "python -m mbc_rl.eval --protocol perception-failure "
                               f"--methods all --out {methods_table.parent}")
    text = "\n".join(lines)
    out.write_text(text)
    return text


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--eval", required=True, type=Path, help="the --out dir of both mbc_rl.eval protocols")
    p.add_argument("--play", nargs="*", type=Path, default=[], help="play.py --out dirs (play.json, play.png)")
    p.add_argument("--rises", nargs="*", type=Path, default=[],
                   help="play.py --out dirs of drop plays on stairs of several risers (--stair-rise)")
    p.add_argument("--curves", nargs="*", type=Path, default=[], help="training-curve PNGs (scripts/plot_runs.py)")
    p.add_argument("--sim2sim", type=Path, default=None, help="mbc_rl.sim2sim.table's Markdown (--out), as a section")
    p.add_argument("--methods-table", type=Path, default=None,
                   help="mbc_rl.eval --methods' Markdown (methods_perception_failure.md), as a section")
    p.add_argument("--blind-eval", type=Path, default=None,
                   help="mbc_rl.eval --protocol perception-failure --out dir of stage1.pt, as a section")
    p.add_argument("--paper-scale", nargs="*", type=Path, default=[],
                   help="mbc_rl.eval JSON of the shipped stage2.pt at the paper's robot counts (GPU), as a section")
    p.add_argument("--manifest", type=Path, default=MANIFEST)
    p.add_argument("--out", type=Path, default=Path("docs/RESULTS.md"))
    args = p.parse_args(argv)
    write_results(args.eval, args.play, args.curves, args.out, args.manifest, args.rises, args.sim2sim,
                  args.methods_table, args.blind_eval, args.paper_scale)
    print(f"[results] wrote {args.out}")


if __name__ == "__main__":
    main()
