"""Evaluation metrics on scripted trajectories (a fall at step k, a stuck robot, a 20 m walk, resets that must not
hide falls, tough-terrain targets and trials), a tipped robot in the real env is recorded and not reset, and both
protocols run end to end on a tiny setup and write their tables with the paper's numbers."""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import math
from pathlib import Path

import pytest
import torch

from configs import terrain as layouts
from mbc_rl import metrics
from mbc_rl.card import card_name
from mbc_rl.eval import CLEARANCE, PAPER_COMPARISON, gap_crossed_x, main as eval_main, tough_target
from mbc_rl.rollout import make_protocol_env, rollout

DT = 0.02
T = 1000  # the comparison protocol's 1000 steps


def walk(speed: float = 1.0, steps: int = T, n: int = 1) -> torch.Tensor:
    return (torch.arange(steps + 1, dtype=torch.float32) * DT * speed).view(-1, 1).repeat(1, n)


def flat_attitude(steps: int = T, n: int = 1) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    zeros = torch.zeros(steps + 1, n)
    return zeros, zeros.clone(), torch.zeros(steps + 1, n, dtype=torch.bool)


def test_a_robot_that_walks_20_m_succeeds_with_mxd_20():
    x = walk()
    roll, pitch, reset = flat_attitude()
    m = metrics.perception_failure_metrics(x, roll, pitch, reset, DT)
    assert m["success"].item() and m["fail_step"].item() == T + 1 and m["cause"].item() == 0
    assert m["x_displacement"].item() == pytest.approx(20.0, abs=1e-4)


@pytest.mark.parametrize("k", [1, 137, 999, 1000])
def test_a_robot_that_falls_at_step_k_fails_there_and_keeps_the_x_it_had(k):
    x = walk()
    roll, pitch, reset = flat_attitude()
    pitch[k:] = 1.31  # just beyond the 1.3 rad limit from step k on
    m = metrics.perception_failure_metrics(x, roll, pitch, reset, DT)
    assert not m["success"].item() and m["fail_step"].item() == k and m["cause"].item() == 1
    assert m["x_displacement"].item() == pytest.approx((k - 1) * DT, abs=1e-5)  # last healthy sample: k - 1


def test_exactly_the_limit_is_not_a_fall_and_negative_roll_is():
    roll, pitch, reset = flat_attitude(n=2)
    pitch[:, 0] = 1.3
    roll[500:, 1] = -1.4
    fail = metrics.failure_step(roll, pitch, reset)
    assert fail.tolist() == [T + 1, 500]


def test_a_stuck_robot_fails_when_a_2_s_window_holds_less_than_10_cm():
    x = walk()
    x[301:] = x[300] + 0.005  # walks 6 m in 6 s, shuffles 5 mm, then stands still
    roll, pitch, reset = flat_attitude()
    m = metrics.perception_failure_metrics(x, roll, pitch, reset, DT)
    # stuck at the first t with x[t] - x[t - 100] < 0.1 m: 6.005 - 0.02 (t - 100) < 0.1, i.e. t = 396
    assert m["fail_step"].item() == 396 and m["cause"].item() == 2 and not m["success"].item()
    assert m["x_displacement"].item() == pytest.approx(6.005, abs=1e-4)
    slow = walk(speed=0.06)  # 0.12 m per 2 s: slow, but not stuck
    assert metrics.perception_failure_metrics(slow, roll, pitch, reset, DT)["success"].item()
    crawl = walk(speed=0.04)  # 0.08 m per 2 s: stuck once the first window is complete
    assert metrics.perception_failure_metrics(crawl, roll, pitch, reset, DT)["fail_step"].item() == 100


def test_a_reset_ends_the_run_and_cannot_hide_a_fall():
    x = walk(n=3)
    roll, pitch, reset = flat_attitude(n=3)
    # robot 0 falls at 400 and the env resets it at 405: back on its feet at the spawn, walking again
    pitch[400:405, 0] = 2.0
    reset[405, 0] = True
    x[405:, 0] = walk(steps=T - 405)[:, 0]
    # robot 1 is reset by a simulator fault at 700 without ever tilting
    reset[700, 1] = True
    x[700:, 1] = 0.0
    m = metrics.perception_failure_metrics(x, roll, pitch, reset, DT)
    assert m["success"].tolist() == [False, False, True]
    assert m["fail_step"].tolist() == [400, 700, T + 1]
    assert m["cause"].tolist() == [1, 3, 0]
    assert m["x_displacement"].tolist() == pytest.approx([399 * DT, 699 * DT, 20.0], abs=1e-4)
    mxd = m["x_displacement"].mean().item()
    assert mxd == pytest.approx((399 + 699 + 1000) * DT / 3, abs=1e-4)


def test_tough_success_needs_the_target_before_any_failure():
    steps = 300
    x = walk(steps=steps, n=4) - 0.5  # from 0.5 m behind the tile centre at 1 m/s: 5.5 m at the end
    roll, pitch, reset = flat_attitude(steps, 4)
    collision = torch.zeros(steps + 1, 4, dtype=torch.bool)
    target = 3.0  # reached at step 175
    pitch[170:, 1] = 1.5  # falls just before the target
    pitch[180:, 2] = 1.5  # falls just after: it crossed
    collision[100, 3] = True  # brushes a pillar on the way
    assert metrics.tough_success(x, target, roll, pitch, reset).tolist() == [True, False, True, True]
    assert metrics.tough_success(x, target, roll, pitch, reset, collision).tolist() == [True, False, True, False]
    assert not metrics.tough_success(x, 6.0, roll, pitch, reset).any()  # never gets there in time


def test_tough_outcome_names_what_ended_each_run():
    steps = 300
    x = walk(steps=steps, n=5) - 0.5  # the target 3.0 m is reached at step 175
    roll, pitch, reset = flat_attitude(steps, 5)
    collision = torch.zeros(steps + 1, 5, dtype=torch.bool)
    pitch[170:, 1] = 1.5  # falls just before the target
    collision[100, 2] = True  # hits a pillar on the way
    reset[50:, 3] = True  # a simulator fault
    x[:, 4] = x[:, 4].clamp(max=2.0)  # healthy, but held short of the target
    names = [metrics.TOUGH_OUTCOMES[int(i)] for i in metrics.tough_outcome(x, 3.0, roll, pitch, reset, collision)]
    assert names == ["success", "tilt", "collision", "fault", "short"]
    pitch[50:, 3] = 1.5  # a tilt at the fault's step: the fault is named
    assert metrics.TOUGH_OUTCOMES[int(metrics.tough_outcome(x, 3.0, roll, pitch, reset, collision)[3])] == "fault"


def test_trials_interleave_the_robots_and_average():
    success = torch.tensor([True, False, True, True, False, False, True, False])  # robot i in trial i % 4
    rates = metrics.trial_rates(success, 4)
    assert rates.tolist() == [0.5, 0.0, 1.0, 0.5]
    assert rates.mean().item() == 0.5
    with pytest.raises(ValueError):
        metrics.trial_rates(success[:7], 4)


def test_the_success_interval_is_wilsons_and_narrows_with_more_robots():
    lo, hi = metrics.wilson_interval(49, 64)  # 76.6 %: the 64-robot discrete rate of stage1.pt
    assert (lo, hi) == (pytest.approx(0.6487, abs=1e-4), pytest.approx(0.8525, abs=1e-4))
    lo4, hi4 = metrics.wilson_interval(196, 256)  # the same rate on 4x the robots: half as wide
    assert lo < lo4 < 196 / 256 < hi4 < hi and (hi4 - lo4) == pytest.approx((hi - lo) / 2, rel=0.05)
    assert metrics.wilson_interval(0, 8)[0] == 0.0 and metrics.wilson_interval(8, 8)[1] == 1.0  # stays in [0, 1]
    assert metrics.wilson_interval(8, 8)[0] > 0.6  # but 8 of 8 is not proof of 100 %
    with pytest.raises(ValueError, match="successes <= n"):
        metrics.wilson_interval(9, 8)


def test_first_true_and_healthy_until():
    mask = torch.tensor([[False, False], [True, False], [True, False]])
    assert metrics.first_true(mask).tolist() == [1, 3]
    values = torch.tensor([[0.0, 10.0], [1.0, 11.0], [2.0, 12.0]])
    assert metrics.healthy_until(values, torch.tensor([1, 3])).tolist() == [0.0, 12.0]
    assert metrics.healthy_until(values, torch.tensor([0, 2])).tolist() == [0.0, 11.0]  # failed at the spawn


def test_a_tipped_robot_in_the_real_env_is_recorded_and_not_reset(one_thread):
    from mbc_rl.controller import random_controller

    env = make_protocol_env("go2_mbc", 2, "cpu", terrain=layouts.flat(), steps=10)
    assert torch.allclose(env.yaw, torch.zeros(2), atol=1e-6)  # every robot faces +x
    roll = 1.5
    env.sim.qpos[1, 3:7] = torch.tensor([math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0])
    env.sim.forward()
    env._refresh_state()
    traj = rollout(env, random_controller(), 10)
    assert not traj.reset.any()  # the protocol env never ends an episode: the fall stays in the trajectory
    assert traj.roll[0, 1].item() == pytest.approx(roll, abs=1e-4)
    m = metrics.perception_failure_metrics(traj.x, traj.roll, traj.pitch, traj.reset, traj.dt)
    assert m["fail_step"].tolist() == [11, 0] and m["cause"].tolist() == [0, 1]
    assert traj.command_x.eq(1.0).all()


def test_tough_targets_come_from_the_generated_tiles():
    from envs.terrain import Terrain

    gap = Terrain(layouts.gap(0.65))
    assert tough_target("gap", gap) == pytest.approx(2.5 + 0.65 + CLEARANCE)  # rings at 1.0 and 2.5 m
    assert gap_crossed_x(gap, ring=0) == pytest.approx(1.0 + 0.65 + CLEARANCE)
    pit = Terrain(layouts.pit(0.5))
    assert tough_target("pit", pit) == pytest.approx(1.0 + 0.5 + 1.0 + CLEARANCE)  # trench 1.5 .. 2.5 m
    assert tough_target("pillars", Terrain(layouts.pillars(0.7, 1.3))) == 4.0


TINY = ["--set", "terrain.num_rows=2", "--set", "terrain.num_cols=2", "--set", "terrain.border_size=2.0"]


@pytest.fixture(scope="module")
def tiny_evals(tmp_path_factory):
    """Both protocols with an untrained controller on a tiny setup: (out dir, perception-failure, tough results)."""
    out = tmp_path_factory.mktemp("eval")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            pf = eval_main(["--protocol", "perception-failure", "--random-init", "--num-envs", "2", "--steps", "110",
                            "--out", str(out), *TINY])
            tough = eval_main(["--protocol", "tough", "--random-init", "--trials", "2", "--envs-per-trial", "1",
                               "--steps", "10", "--out", str(out), *TINY])
    finally:
        torch.set_num_threads(threads)
    return out, pf, tough


def test_both_protocols_end_to_end_on_a_tiny_setup(tiny_evals):
    tmp_path, pf, tough = tiny_evals
    saved = json.loads((tmp_path / "eval_perception_failure.json").read_text())
    assert set(saved["layouts"]) == {"up", "down", "discrete"} and saved["num_envs"] == 2
    assert all(row["map_max_abs"] == 0.0 for row in saved["layouts"].values())  # the height map is zero throughout
    assert saved["paper"]["Ours"]["Stair MXD"] == PAPER_COMPARISON["Ours"][3]
    assert saved["best_mxd_m"] == pytest.approx(2.2)
    md = (tmp_path / "eval_perception_failure.md").read_text()
    assert "| paper: Ours | 97 % | 100 % | 90 % | 19.97 | 17.04 |" in md
    # an untrained controller stands still: stuck once a whole 2 s window has passed
    assert pf["ours"]["Up Stair Success"] == 0.0 and saved["layouts"]["up"]["failures"]["stuck"] == 2
    assert saved["layouts"]["up"]["success_ci95"] == [0.0, pytest.approx(0.6576, abs=1e-4)]  # 0 of 2 robots
    assert "| up | 0.0 % | 0-66 % | " in md and "95 % interval (2 robots)" in md
    assert len(tough["rows"]) == 12 and all(len(r["trial_rates"]) == 2 for r in tough["rows"].values())
    gaps = [r for r in tough["rows"].values() if r["terrain"] == "gap"]  # where robots are lost: the first gap alone
    assert len(gaps) == 4 and all(r["success_rate"] <= r["first_gap_rate"] <= 1.0 for r in gaps)
    assert not any("first_gap_rate" in r for r in tough["rows"].values() if r["terrain"] != "gap")
    md = (tmp_path / "eval_tough.md").read_text()
    assert "| 0.35 m | 0.0 % (sd 0.0) | 99.3 % | 0.30 m |" in md and "size 0.7, distance 1.3" in md


def test_layouts_runs_only_the_named_layouts_and_leaves_the_comparison_row_out(tiny_evals, tmp_path, one_thread):
    with contextlib.redirect_stdout(io.StringIO()):
        pf = eval_main(["--protocol", "perception-failure", "--random-init", "--num-envs", "2", "--steps", "110",
                        "--layouts", "down", "--out", str(tmp_path), *TINY])
    assert set(pf["layouts"]) == {"down"} and pf["ours"] is None
    full = tiny_evals[1]["layouts"]["down"]  # the same layout inside the full run: a part reads as the whole does
    assert pf["layouts"]["down"]["mxd_m"] == full["mxd_m"] and pf["layouts"]["down"]["failures"] == full["failures"]
    assert "| **ours** | only down run (`--layouts`)" in (tmp_path / "eval_perception_failure.md").read_text()


def test_join_makes_layout_parts_the_whole_protocol_and_refuses_parts_of_different_runs(tiny_evals, tmp_path):
    full = json.loads((tiny_evals[0] / "eval_perception_failure.json").read_text())
    paths = []
    for names in (["up", "down"], ["discrete"]):  # the full run cut into two --layouts parts
        part = {**full, "layouts": {n: full["layouts"][n] for n in names}, "ours": None, "seconds": 1.5,
                "command": f"python -m mbc_rl.eval --layouts {','.join(names)}"}
        paths.append(tmp_path / f"{names[0]}.json")
        paths[-1].write_text(json.dumps(part))
    with contextlib.redirect_stdout(io.StringIO()):
        joined = eval_main(["--protocol", "perception-failure", "--join", *map(str, paths), "--out", str(tmp_path)])
    assert joined["ours"] == full["ours"] and list(joined["layouts"]) == ["up", "down", "discrete"]
    assert joined["seconds"] == 3.0 and "--layouts up,down\n    python -m mbc_rl.eval --layouts discrete" in \
        joined["command"]
    assert "| **ours** | 0 % |" in (tmp_path / "eval_perception_failure.md").read_text()
    odd = json.loads(paths[1].read_text())
    paths[1].write_text(json.dumps({**odd, "num_envs": 3}))
    with pytest.raises(SystemExit, match="the parts differ in num_envs"):
        eval_main(["--protocol", "perception-failure", "--join", *map(str, paths), "--out", str(tmp_path)])
    with pytest.raises(SystemExit, match="fix: run the missing layouts with --layouts"):
        eval_main(["--protocol", "perception-failure", "--join", str(paths[0]), "--out", str(tmp_path)])


def test_rows_runs_only_the_named_tough_settings_and_the_page_refuses_them(tiny_evals, tmp_path, one_thread):
    from scripts.write_results import paper_scale_section

    with contextlib.redirect_stdout(io.StringIO()):
        part = eval_main(["--protocol", "tough", "--random-init", "--trials", "2", "--envs-per-trial", "1",
                          "--steps", "10", "--rows", "gap:0.45,pillars:0.5/1.5", "--out", str(tmp_path), *TINY])
    assert list(part["rows"]) == ["gap 0.45", "pillars (0.5, 1.5)"]
    full = tiny_evals[2]["rows"]  # a spot check reads as the same setting inside the whole protocol
    assert all(part["rows"][k]["trial_rates"] == full[k]["trial_rates"] for k in part["rows"])
    md = (tmp_path / "eval_tough.md").read_text()
    assert "| 0.35 m | not run | 99.3 % | 0.30 m | not run |" in md and "| 0.45 m | 0.0 % (sd 0.0) | 98.3 % |" in md
    shipped = tmp_path / "stage2.pt"
    shipped.write_bytes(b"weights")
    sha = hashlib.sha256(b"weights").hexdigest()
    (tmp_path / "part.json").write_text(json.dumps({**part, "checkpoint_sha256": sha}))
    with pytest.raises(SystemExit, match="holds 2 of the tough protocol's settings"):
        paper_scale_section([tmp_path / "part.json"], shipped)


@pytest.mark.parametrize("argv, message", [
    (["--protocol", "perception-failure", "--layouts", "up,sideways"], "valid: up,down,discrete"),
    (["--protocol", "tough", "--layouts", "up"], "fix: --protocol perception-failure"),
    (["--protocol", "tough", "--rows", "gap:0.4"], "valid: gap:0.35,gap:0.45"),
    (["--protocol", "perception-failure", "--rows", "gap:0.35"], "fix: --protocol tough"),
])
def test_bad_layouts_name_the_valid_ones_or_the_fix(argv, message, tmp_path, one_thread):
    with pytest.raises(SystemExit, match=message):
        eval_main([*argv, "--random-init", "--num-envs", "2", "--out", str(tmp_path), *TINY])


def test_results_md_puts_our_numbers_beside_the_papers_with_the_commands(tiny_evals, tmp_path, one_thread):
    from scripts.write_results import write_results
    from tests.test_play import TINY_ARGS, import_play

    eval_dir, pf, _ = tiny_evals
    play_dir = tmp_path / "play_stairs"
    with contextlib.redirect_stdout(io.StringIO()):
        play = import_play().main(["--random-init", "--num-envs", "2", "--duration", "1s", "--drop-heightmap-at",
                                   "0.5s", "--terrain", "stairs", "--no-video", "--out", str(play_dir), *TINY_ARGS])
    out = tmp_path / "docs" / "RESULTS.md"
    curve = tmp_path / "docs" / "figures" / "stage1_training.png"
    curve.parent.mkdir(parents=True)
    curve.write_bytes(b"png")
    blind_dir = tmp_path / "play_stairs_blind"  # the ablation: the blind agent alone after the drop
    with contextlib.redirect_stdout(io.StringIO()):
        blind = import_play().main(["--random-init", "--num-envs", "2", "--duration", "1s", "--drop-heightmap-at",
                                    "0.5s", "--percep-off-after-drop", "--terrain", "stairs", "--no-video", "--out",
                                    str(blind_dir), *TINY_ARGS])
    low_dir = tmp_path / "play_stairs_low"  # the riser sweep: a lower riser sorts above the protocol's 0.13 m
    with contextlib.redirect_stdout(io.StringIO()):
        low = import_play().main(["--random-init", "--num-envs", "2", "--duration", "1s", "--drop-heightmap-at",
                                  "0.5s", "--terrain", "stairs", "--stair-rise", "0.05", "--no-video", "--out",
                                  str(low_dir), *TINY_ARGS])
    assert low["stair_rise_m"] == pytest.approx(0.05) and play["stair_rise_m"] == pytest.approx(0.13)
    with pytest.raises(SystemExit, match="not a both-agents stairs play with a drop"):
        write_results(eval_dir, [], [], out, rise_dirs=[blind_dir])
    text = write_results(eval_dir, [play_dir, blind_dir], [curve], out, rise_dirs=[play_dir, low_dir])
    sweep = text.split("## Stairs: the walking share by riser height")[1]
    rows = [line for line in sweep.splitlines() if line.startswith("| 0.")]
    assert [r.split(" | ")[0] for r in rows] == ["| 0.05", "| 0.13"], rows
    assert rows[0].startswith(f"| 0.05 | 2 | 0.5 s | {low['falls_before_drop']} / {low['falls_after_drop']} | ")
    assert "    python play.py --random-init --num-envs 2 --duration 1s --drop-heightmap-at 0.5s --terrain stairs " \
           "--stair-rise 0.05" in text
    assert "| 2 (`stage2.pt`) |" in text and "![stage1_training](figures/stage1_training.png)" in text
    # CPU numbers differ between CPU models: the page and each table name the processor they came from
    assert pf["card"] == card_name("cpu") and f"(this page: {pf['card']})" in text
    assert f"Device: cpu ({pf['card']}), seed 0" in text and play["card"] == pf["card"]
    assert "| paper: Ours | 97 % | 100 % | 90 % | 19.97 | 17.04 |" in text  # the comparison table, ours on top
    assert f"| **ours** | {pf['ours']['Up Stair Success']:.0f} % |" in text
    assert "| Gap | ours | paper | Pit | ours | paper | Pillar | ours | paper |" in text
    assert "    python -m mbc_rl.eval --protocol perception-failure --random-init" in text  # each table's command
    assert (f"| stairs | 2 | 0.5 s | both agents | {play['falls_before_drop']} / {play['falls_after_drop']} | "
            f"{100 * play['walking_forward_before_drop']:.0f} % of 2 |") in text
    assert (f"| stairs | 2 | 0.5 s | blind agent alone | {blind['falls_before_drop']} / {blind['falls_after_drop']} |"
            in text)
    assert "    python play.py --random-init" in text and (out.parent / "figures/results_drop_stairs.png").is_file()
    assert "--percep-off-after-drop" in text and (out.parent / "figures/results_drop_stairs_blind_alone.png").is_file()
    with pytest.raises(SystemExit, match="python -m mbc_rl.eval --protocol tough"):
        write_results(tmp_path, [], [], tmp_path / "RESULTS.md")  # no evaluations there: the command that makes them


def test_results_md_takes_the_blind_agents_evaluation_as_a_section(tiny_evals, tmp_path, one_thread):
    from scripts.write_results import write_results

    eval_dir, _, _ = tiny_evals
    with pytest.raises(SystemExit, match="not of a stage-1 checkpoint"):  # a stage-2 (here untrained) controller's
        write_results(eval_dir, [], [], tmp_path / "RESULTS.md", blind_eval=eval_dir)
    blind_dir = tmp_path / "eval_blind"
    with contextlib.redirect_stdout(io.StringIO()):
        blind = eval_main(["--protocol", "perception-failure", "--checkpoint", "resources/policies/go2_mbc/stage1.pt",
                           "--num-envs", "2", "--steps", "60", "--out", str(blind_dir), *TINY])
    text = write_results(eval_dir, [], [], tmp_path / "RESULTS.md", blind_eval=blind_dir)
    section = text.split("## Perception failure, the stage-1 blind agent alone")[1]
    assert "blind agent only" in section and f"| **ours** | {blind['ours']['Up Stair Success']:.0f} % |" in section
    assert "--checkpoint resources/policies/go2_mbc/stage1.pt" in section
    # the evaluated file's bytes: what a page built from the JSON later checks it still shows
    shipped = Path("resources/policies/go2_mbc/stage1.pt").read_bytes()
    assert blind["checkpoint_sha256"] == hashlib.sha256(shipped).hexdigest()


def test_paper_scale_section_shows_only_evaluations_of_the_shipped_file(tiny_evals, tmp_path):
    from scripts.write_results import paper_scale_section

    eval_dir, pf, tough = tiny_evals
    shipped = tmp_path / "stage2.pt"
    shipped.write_bytes(b"the shipped weights")
    sha, runs = hashlib.sha256(shipped.read_bytes()).hexdigest(), []
    for name, result in (("pf", pf), ("tough", tough)):
        runs.append(tmp_path / f"{name}.json")
        runs[-1].write_text(json.dumps({**result, "checkpoint_sha256": sha}))
    text = "\n".join(paper_scale_section(runs, shipped))
    assert "### Perception failure, height map zero" in text and "### Tough terrains, perception on" in text
    assert "| paper: Ours | 97 % | 100 % | 90 % | 19.97 | 17.04 |" in text and "| Gap | ours | paper |" in text
    shipped.write_bytes(b"re-shipped weights")  # the file changed after the runs: their numbers are another file's
    with pytest.raises(SystemExit, match="another file than"):
        paper_scale_section(runs, shipped)


def test_results_md_takes_the_sim_to_sim_table_as_a_section(tiny_evals, tmp_path):
    from scripts.write_results import write_results

    eval_dir, _, _ = tiny_evals
    table = tmp_path / "sim2sim_table.md"
    table.write_text("# Sim-to-sim: MuJoCo-Warp protocol vs plain C MuJoCo\n\n| controller | terrain |\n|---|---|\n")
    with pytest.raises(SystemExit, match="python -m mbc_rl.sim2sim.table"):
        write_results(eval_dir, [], [], tmp_path / "RESULTS.md", sim2sim=tmp_path / "missing.md")
    text = write_results(eval_dir, [], [], tmp_path / "RESULTS.md", sim2sim=table)
    assert "\n## Sim-to-sim: MuJoCo-Warp protocol vs plain C MuJoCo\n" in text and "| controller | terrain |" in text
