"""scripts/plot_runs.py --summary: a run's progress from its TensorBoard events, without the plots."""

from __future__ import annotations

import json
import lzma
import subprocess
import sys
from pathlib import Path

from torch.utils.tensorboard import SummaryWriter

REPO = Path(__file__).resolve().parents[1]


def test_summary_reads_first_last_and_the_last_tenth(tmp_path):
    writer = SummaryWriter(log_dir=str(tmp_path))
    for step in range(20):
        writer.add_scalar("/Curriculum/level_stairs_up", float(step), step)
        writer.add_scalar("Train/mean_reward", 10.0 - step, step)
        writer.add_scalar("Loss/not_summarised", 1.0, step)
    writer.close()
    result = subprocess.run([sys.executable, "scripts/plot_runs.py", "--summary", str(tmp_path)], cwd=REPO,
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]
    run = json.loads(result.stdout)[str(tmp_path)]
    assert set(run) == {"/Curriculum/level_stairs_up", "Train/mean_reward"}
    assert run["/Curriculum/level_stairs_up"] == {"first": [0, 0.0], "last": [19, 19.0], "last_tenth_mean": 18.5}
    assert run["Train/mean_reward"]["last"] == [19, -9.0]


def test_summary_counts_the_iterations_at_the_rate_floor(tmp_path):
    sys.path.insert(0, str(REPO))
    from mbc_rl.algorithms.ppo_base import LR_MIN
    from scripts.plot_runs import LR_FLOOR

    assert LR_FLOOR == LR_MIN
    writer = SummaryWriter(log_dir=str(tmp_path))
    for step in range(20):  # 5 of 20 at the floor
        writer.add_scalar("Loss/learning_rate", LR_MIN if step % 4 == 0 else 3e-4, step)
    writer.close()
    result = subprocess.run([sys.executable, "scripts/plot_runs.py", "--summary", str(tmp_path)], cwd=REPO,
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]
    assert json.loads(result.stdout)[str(tmp_path)] == {"lr_at_floor_share": 0.25}
    # a fixed rate (stage 2's blind 1e-5) is at the floor by the table, not the rule: no share
    (tmp_path / "train_cfg.json").write_text(json.dumps({"train": {"algorithm": {"schedule": "fixed"}}}))
    result = subprocess.run([sys.executable, "scripts/plot_runs.py", "--summary", str(tmp_path)], cwd=REPO,
                            capture_output=True, text=True, timeout=120)
    assert json.loads(result.stdout)[str(tmp_path)] == {}


def test_best_names_the_run_with_the_highest_last_tenth(tmp_path):
    runs = []
    for name, top in (("a", 3.0), ("b", 5.0), ("c", 4.0)):
        writer = SummaryWriter(log_dir=str(tmp_path / name))
        for step in range(10):
            writer.add_scalar("/Curriculum/level_stairs_up", top * step / 9, step)
        writer.close()
        runs.append(str(tmp_path / name))
    empty = tmp_path / "d"
    SummaryWriter(log_dir=str(empty)).close()  # a run cut before its first log is passed over, not an error
    result = subprocess.run([sys.executable, "scripts/plot_runs.py", "--best", "/Curriculum/level_stairs_up", *runs,
                             str(empty)], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.strip() == runs[1]
    missing = subprocess.run([sys.executable, "scripts/plot_runs.py", "--best", "/no/such/tag", *runs], cwd=REPO,
                             capture_output=True, text=True, timeout=120)
    assert missing.returncode != 0 and "no run logged /no/such/tag" in missing.stderr


def test_saved_curves_stand_in_for_the_run_they_came_from(tmp_path):
    writer = SummaryWriter(log_dir=str(tmp_path / "run"))
    for step in range(20):
        writer.add_scalar("Train/mean_reward", 0.123456789 * step, step)
        writer.add_scalar("/Curriculum/level_gap", step / 19, step)
        writer.add_scalar("Loss/unplotted", 1.0, step)
    writer.close()
    saved = tmp_path / "run.curves.json"
    plot = [sys.executable, "scripts/plot_runs.py"]
    result = subprocess.run([*plot, str(tmp_path / "run"), "--save-curves", str(saved)], cwd=REPO,
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]
    curves = json.loads(saved.read_text())
    assert set(curves) == {"Train/mean_reward", "/Curriculum/level_gap"}  # the panels and levels only
    assert curves["Train/mean_reward"][19] == [19, 2.3457]  # 5 significant digits
    summary = subprocess.run([*plot, "--summary", str(saved)], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert json.loads(summary.stdout)[str(saved)]["Train/mean_reward"]["last"] == [19, 2.3457]
    drawn = subprocess.run([*plot, str(saved), str(tmp_path / "run"), "--out", str(tmp_path / "f.png")], cwd=REPO,
                           capture_output=True, text=True, timeout=120)
    assert drawn.returncode == 0 and (tmp_path / "f.png").stat().st_size > 0, drawn.stderr[-2000:]
    packed = tmp_path / "run.curves.json.xz"  # docs/runs/ keeps them compressed: the same curves, read back alike
    result = subprocess.run([*plot, str(tmp_path / "run"), "--save-curves", str(packed)], cwd=REPO,
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]
    assert json.loads(lzma.decompress(packed.read_bytes())) == curves
    summary = subprocess.run([*plot, "--summary", str(packed)], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert json.loads(summary.stdout)[str(packed)]["Train/mean_reward"]["last"] == [19, 2.3457]
    bad = subprocess.run([*plot, str(tmp_path / "run"), "--save-curves", str(tmp_path / "x.json")], cwd=REPO,
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode != 0 and "must end in .curves.json" in bad.stderr
