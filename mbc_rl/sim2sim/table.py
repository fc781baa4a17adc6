"""The sim-to-sim table: MuJoCo-Warp's perception-failure protocol (mbc_rl.eval JSON) beside C MuJoCo
(sim2sim.json files), per controller, terrain and mode, with the commands that made each number.

    python -m mbc_rl.sim2sim.table --runs out/sim2sim --warp stage2.pt=out/eval_s2/eval_perception_failure.json \
        --warp stage1.pt=out/eval_s1/eval_perception_failure.json --out out/sim2sim_table.md

make results puts this table into docs/RESULTS.md.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

EVAL_LAYOUT = {"stairs": "up", "stairs_down": "down", "discrete": "discrete"}  # terrain -> mbc_rl.eval layout


def cell(success: float, mxd: float) -> str:
    return f"{100 * success:.0f} % / {mxd:.2f} m"


def rows(runs: list[dict], warp: dict[str, dict]) -> list[str]:
    lines = ["| controller | terrain | mode | MuJoCo-Warp (success / MXD) | C MuJoCo (success / MXD) | C MuJoCo falls, "
             "stuck | C MuJoCo robot-s per s |", "|---" * 7 + "|"]
    for r in sorted(runs, key=lambda r: (r["_name"], list(EVAL_LAYOUT).index(r["terrain"]) if r["terrain"] in
                                         EVAL_LAYOUT else 9, r["terrain"], r["mode"])):
        w = warp.get(r["_name"], {}).get("layouts", {}).get(EVAL_LAYOUT.get(r["terrain"], ""))
        ours = cell(r["protocol"]["success_rate"], r["protocol"]["mxd_m"])
        theirs = cell(w["success_rate"], w["mxd_m"]) if (w and r["mode"] == "off") else "-"
        f = r["protocol"]["failures"]
        lines.append(f"| {r['_name']} | {r['terrain']} | {r['mode']} | {theirs} | {ours} | {f['tilt']}, {f['stuck']} | "
                     f"{r['robot_seconds_per_wall_second']:.0f} |")
    return lines


def main(argv: list[str] | None = None) -> str:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", required=True, help="a directory searched for sim2sim.json files")
    p.add_argument("--warp", action="append", default=[], metavar="NAME=EVAL_JSON",
                   help="controller name (as in the rows) = mbc_rl.eval's eval_perception_failure.json")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    runs = []
    for path in sorted(Path(args.runs).rglob("sim2sim.json")):
        r = json.loads(path.read_text())
        r["_name"] = Path(r["controller"].split()[2]).name if r["controller"].startswith("stage") else r["controller"]
        runs.append(r)
    warp = {}
    for item in args.warp:
        name, _, file = item.partition("=")
        warp[name] = json.loads(Path(file).read_text())
    lines = ["# Sim-to-sim: MuJoCo-Warp protocol vs plain C MuJoCo", "",
             "Each shipped controller exported (`python -m mbc_rl.export --checkpoint resources/policies/go2_mbc/"
             "stage<k>.pt --out out/ctl<k>`) and run by `python -m mbc_rl.sim2sim` in C MuJoCo on box courses "
             "(vertical risers, straight along +x, mbc_rl/sim2sim/courses.py), beside MuJoCo-Warp's perception-failure "
             "protocol (`python -m mbc_rl.eval --protocol perception-failure`: the same straight flights, box geoms on "
             "hfield blocks, envs/terrain.py). "
             "Success: no tilt > 1.3 rad, no stuck window (< 0.1 m in 2 s), no fault in the run; MXD: mean x "
             "displacement to the first failure (mbc_rl/metrics.py, both columns). Mode off = map dark from the first "
             "step (the protocol); on = map on; drop = dark from 5 s. MuJoCo-Warp numbers only where the protocol is "
             "the same (mode off).", "",
             "What differs besides the simulator: the ground's extent (C MuJoCo's course is one lane of boxes per robot, "
             "MuJoCo-Warp's a grid of tiles), C MuJoCo runs the nominal robot (no mass / CoM / friction / motor-strength / Kp-Kd "
             "randomization, no observation noise; the action delay is drawn per robot in controller.json's 0-20 ms "
             "and the map noise of Table 4 is on), and the export carries no VAE, so the PNG has no gate read-out. "
             "The blind stage-1 agent ignores the map, so its on / off / drop rows are the same run.", "",
             *rows(runs, warp), "", "Commands:", ""]
    lines[-2:-2] = ["Speed, the protocol's 1000 steps on 0.13 m up stairs, map off, same robots (robot-seconds simulated "
                    "per wall-second; C MuJoCo: one process per core):", ""] + [
        f"- {name}: MuJoCo-Warp CPU {w['num_envs'] * w['steps'] * w['best_mxd_m'] / w['steps'] / w['layouts']['up']['seconds']:.1f}, "
        f"C MuJoCo {r['robot_seconds_per_wall_second']:.1f}"
        for name, w in warp.items() for r in runs if r["_name"] == name and r["terrain"] == "stairs" and r["mode"] == "off"] + [""]
    for name, w in warp.items():
        lines.append(f"- MuJoCo-Warp, {name}: `{w['command']}` ({w['num_envs']} robots, {w['steps']} steps, "
                     f"{w['seconds']:.0f} s for its three layouts)")
    for r in runs:
        lines.append(f"- C MuJoCo, {r['_name']}, {r['terrain']}, {r['mode']}: `{r['command']}` ({r['wall_s']:.1f} s)")
    text = "\n".join(lines) + "\n"
    Path(args.out).write_text(text)
    print(text)
    return text


if __name__ == "__main__":
    main()
