"""scripts/ship_policy.py: each method's weights ship to its own file, weights only, in float16."""

import json
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
import ship_policy  # noqa: E402
from mbc_rl.checkpoint import load_checkpoint, vae_fingerprint  # noqa: E402


@pytest.mark.parametrize("method, stage, relative", [("mbc", 1, "go2_mbc/stage1.pt"), ("mbc", 2, "go2_mbc/stage2.pt"),
                                                      ("mbc_no_reg", 2, "mbc_no_reg/stage2.pt"),
                                                      ("baseline", 1, "baseline/policy.pt"),
                                                      ("rma", 2, "rma/stage2.pt")])
def test_each_method_ships_to_the_file_eval_reads(tmp_path, method, stage, relative):
    from mbc_rl.methods import get_method

    assert ship_policy.destination(method, stage, tmp_path) == tmp_path / relative
    if stage == get_method(method).stages[-1]:  # the deployable stage is what `mbc_rl.eval --methods` looks for
        assert ship_policy.destination(method, stage, tmp_path) == get_method(method).shipped_checkpoint(tmp_path)


def test_a_stage_the_method_does_not_train_is_a_clear_error(tmp_path):
    with pytest.raises(SystemExit, match="mbc_no_reg trains stage 2, not 1"):
        ship_policy.destination("mbc_no_reg", 1, tmp_path)


def test_a_stage_that_does_not_deploy_ships_nothing(tmp_path):
    with pytest.raises(SystemExit, match="rma's stage 1 does not deploy"):  # RMA's phase 1 needs privileged obs
        ship_policy.destination("rma", 1, tmp_path)


def test_a_single_policy_checkpoint_ships_without_optimizer_or_tau(tmp_path):
    ckpt = tmp_path / "model_40.pt"
    torch.save({"actor_state_dict": {"w": torch.ones(2, 3)}, "optimizer_state_dict": {"lr": 1.0}, "iter": 40,
                "format": "policy", "curriculum_levels": torch.zeros(4)}, ckpt)
    ship_policy.main([str(ckpt), "--method", "baseline", "--stage", "1", "--card", "cpu", "--num-envs", "8",
                      "--git-commit", "abc", "--root", str(tmp_path / "policies")])
    out = tmp_path / "policies" / "baseline" / "policy.pt"
    state = torch.load(out, weights_only=False)
    assert set(state) == {"actor_state_dict", "iter", "format"}
    assert state["actor_state_dict"]["w"].dtype == torch.float16
    entry = json.loads((out.parent / "manifest.json").read_text())["stage1"]
    assert entry["iterations"] == 40 and entry["env_steps"] == 40 * 8 * 21 and "tau" not in entry


def test_deploy_only_drops_the_critics_and_still_plays(tmp_path):
    from mbc_rl.controller import load_controller  # the loader play, eval and export share

    shipped = Path(__file__).resolve().parents[1] / "resources/policies/go2_mbc/stage2.pt"
    ckpt = tmp_path / "model.pt"
    torch.save(torch.load(shipped, weights_only=False), ckpt)
    ship_policy.main([str(ckpt), "--method", "mbc_no_reg", "--stage", "2", "--card", "cpu", "--deploy-only",
                      "--root", str(tmp_path / "policies")])
    out = tmp_path / "policies" / "mbc_no_reg" / "stage2.pt"
    state = torch.load(out, weights_only=False)
    assert "critic_state_dict" not in state["blind"] and "critic_state_dict" not in state["percep"]
    assert out.stat().st_size < 0.7 * shipped.stat().st_size
    assert json.loads((out.parent / "manifest.json").read_text())["stage2"]["deploy_only"] is True
    assert load_controller(str(out), device="cpu") is not None


def test_a_stage2_file_names_its_stage1_files_vae_instead_of_copying_it(tmp_path, monkeypatch):
    from mbc_rl.controller import load_controller

    repo = Path(__file__).resolve().parents[1]
    monkeypatch.chdir(repo)  # the stage-1 path inside the file is repo-relative, as training wrote it
    shipped = load_checkpoint(repo / "resources/policies/go2_mbc/stage2.pt")  # vae_from resolved
    stage1_vae = torch.load(repo / "resources/policies/go2_mbc/stage1.pt", weights_only=False)["vae_state_dict"]
    assert shipped["stage1"]["checkpoint"] == "resources/policies/go2_mbc/stage1.pt"
    assert all(torch.equal(shipped["vae_state_dict"][k], stage1_vae[k]) for k in stage1_vae)
    ckpt = tmp_path / "model.pt"
    torch.save({k: v for k, v in shipped.items() if k != "vae_from"}, ckpt)  # as training writes it: a VAE copy
    for deploy in ([], ["--deploy-only"]):  # a file that trains on shares it too (stage 2 never moves the VAE)
        ship_policy.main([str(ckpt), "--method", "mbc_no_vae", "--stage", "2", "--card", "cpu", *deploy,
                          "--root", str(tmp_path / "policies")])
        out = tmp_path / "policies" / "mbc_no_vae" / "stage2.pt"
        state = torch.load(out, weights_only=False)
        assert "vae_state_dict" not in state and state["vae_from"] == "resources/policies/go2_mbc/stage1.pt"
        assert state["vae_sha"] == vae_fingerprint(stage1_vae)  # checked when the file is read
        assert ("critic_state_dict" in state["blind"]) == (not deploy)
    monkeypatch.chdir(tmp_path)  # found from the repo root wherever we run
    vae = load_controller(str(out), device="cpu").vae.state_dict()
    assert all(torch.equal(vae[k], stage1_vae[k].float()) for k in vae)

    changed = {k: v + 1 for k, v in shipped["vae_state_dict"].items()}  # not stage 1's VAE: kept
    torch.save({**{k: v for k, v in shipped.items() if k != "vae_from"}, "vae_state_dict": changed}, ckpt)
    monkeypatch.chdir(repo)
    ship_policy.main([str(ckpt), "--method", "mbc_no_vae", "--stage", "2", "--card", "cpu", "--deploy-only",
                      "--root", str(tmp_path / "policies")])
    assert "vae_state_dict" in torch.load(out, weights_only=False)

    state["vae_from"] = "resources/policies/nowhere/stage1.pt"
    torch.save({k: v for k, v in state.items()}, tmp_path / "orphan.pt")
    with pytest.raises(FileNotFoundError, match="git checkout -- resources/policies/nowhere/stage1.pt"):
        load_controller(str(tmp_path / "orphan.pt"), device="cpu")


def test_int8_halves_a_deploy_only_file_and_plays_within_half_a_step(tmp_path):
    from mbc_rl.controller import load_controller

    shipped = Path(__file__).resolve().parents[1] / "resources/policies/go2_mbc/stage2.pt"  # float16 actors, int8 critics
    sizes = {}
    for int8 in (False, True):
        root = tmp_path / ("int8" if int8 else "float16")
        ship_policy.main([str(shipped), "--method", "mbc_no_reg", "--stage", "2", "--card", "cpu", "--deploy-only",
                          *(["--int8"] if int8 else []), "--root", str(root)])
        sizes[int8] = (root / "mbc_no_reg" / "stage2.pt").stat().st_size
    out = tmp_path / "int8" / "mbc_no_reg" / "stage2.pt"
    assert sizes[True] < 0.55 * sizes[False]
    raw = torch.load(out, weights_only=False)["percep"]["actor_state_dict"]
    assert raw["mlp.0.weight"]["int8_rows"].dtype == torch.int8  # the file holds int8, the loader gives float32
    before, after = (load_checkpoint(p)["percep"]["actor_state_dict"] for p in (shipped, out))
    assert before.keys() == after.keys()
    for key, w in before.items():
        step = w.float().abs().amax(dim=1, keepdim=True) / 127 if w.dim() == 2 else 0.0
        assert after[key].shape == w.shape
        assert torch.all((after[key].float() - w.float()).abs() <= 0.5 * step + 1e-3 * w.float().abs() + 1e-7), key
    assert not torch.equal(after["mlp.0.weight"].float(), before["mlp.0.weight"].float())  # it did quantize
    assert json.loads((out.parent / "manifest.json").read_text())["stage2"]["int8"] is True
    assert load_controller(str(out), device="cpu") is not None


def test_int8_without_deploy_only_is_refused(tmp_path):
    shipped = Path(__file__).resolve().parents[1] / "resources/policies/go2_mbc/stage2.pt"
    with pytest.raises(SystemExit):
        ship_policy.main([str(shipped), "--stage", "2", "--card", "cpu", "--int8", "--root", str(tmp_path)])


def test_int8_keeps_an_all_zero_row_zero_and_finite():
    from mbc_rl.checkpoint import dequantize_int8, quantize_int8

    w = torch.randn(4, 512)
    w[1] = 0.0  # a dead unit's row: its scale must not be 0 (0/0 would put NaN into the int8 entries)
    back = dequantize_int8(quantize_int8({"w": w}))["w"]
    assert torch.isfinite(back).all() and torch.equal(back[1], torch.zeros(512))
    assert torch.all((back - w).abs() <= 0.5 * w.abs().amax(dim=1, keepdim=True) / 127 + 1e-6)


def test_int8_critics_quantize_the_critics_alone_and_the_file_trains_on(tmp_path):
    from mbc_rl.checkpoint import dequantize_int8

    repo = Path(__file__).resolve().parents[1]
    ckpt = tmp_path / "model.pt"
    full = load_checkpoint(repo / "resources/policies/go2_mbc/stage2.pt")
    torch.save({k: v for k, v in full.items() if k != "vae_from"}, ckpt)
    sizes = {}
    for flag in ([], ["--int8-critics"]):
        root = tmp_path / ("int8" if flag else "float16")
        ship_policy.main([str(ckpt), "--method", "mbc_no_reg", "--stage", "2", "--card", "cpu", *flag,
                          "--root", str(root)])
        sizes[bool(flag)] = (root / "mbc_no_reg" / "stage2.pt").stat().st_size
    out = tmp_path / "int8" / "mbc_no_reg" / "stage2.pt"
    raw = torch.load(out, weights_only=False)
    for agent in ("blind", "percep"):
        assert raw[agent]["critic_state_dict"]["mlp.0.weight"]["int8_rows"].dtype == torch.int8
        assert raw[agent]["actor_state_dict"]["mlp.0.weight"].dtype == torch.float16  # the actors act as before
    plain = load_checkpoint(tmp_path / "float16" / "mbc_no_reg" / "stage2.pt")
    back = load_checkpoint(out)
    for agent in ("blind", "percep"):
        assert all(torch.equal(back[agent]["actor_state_dict"][k], w)
                   for k, w in plain[agent]["actor_state_dict"].items())
        critic = back[agent]["critic_state_dict"]
        assert critic.keys() == plain[agent]["critic_state_dict"].keys()
        assert not torch.equal(critic["mlp.0.weight"], plain[agent]["critic_state_dict"]["mlp.0.weight"].float())
    assert torch.equal(dequantize_int8(raw["blind"]["critic_state_dict"]["mlp.0.weight"]),
                       back["blind"]["critic_state_dict"]["mlp.0.weight"])
    assert sizes[True] < sizes[False] - 0.4e6  # two critics of 0.68 MB each, halved
    assert json.loads((out.parent / "manifest.json").read_text())["stage2"]["int8_critics"] is True
    with pytest.raises(SystemExit):  # a deploy-only file has no critics to quantize
        ship_policy.main([str(ckpt), "--method", "mbc_no_reg", "--stage", "2", "--card", "cpu", "--int8-critics",
                          "--deploy-only", "--root", str(tmp_path)])


def test_the_shipped_mbc_files_hold_int8_critics_and_float16_actors():
    repo = Path(__file__).resolve().parents[1]
    stage1 = torch.load(repo / "resources/policies/go2_mbc/stage1.pt", weights_only=False)
    stage2 = torch.load(repo / "resources/policies/go2_mbc/stage2.pt", weights_only=False)
    for agent in (stage1, stage2["blind"], stage2["percep"]):
        assert agent["critic_state_dict"]["mlp.0.weight"]["int8_rows"].dtype == torch.int8
        assert agent["actor_state_dict"]["mlp.0.weight"].dtype == torch.float16


def test_a_stage1_fine_tune_ships_with_the_vae_the_stage2_files_name(tmp_path, capsys):
    repo = Path(__file__).resolve().parents[1]
    shipped = torch.load(repo / "resources/policies/go2_mbc/stage1.pt", weights_only=False)
    tuned = {**shipped, "iter": shipped["iter"] + 10, "vae_tau": 0.5,
             "vae_state_dict": {k: v + 1 for k, v in shipped["vae_state_dict"].items()},  # stage 1 trains it on
             "actor_state_dict": {k: v + 1 for k, v in shipped["actor_state_dict"].items()}}
    ckpt = tmp_path / "model.pt"
    torch.save(tuned, ckpt)
    root = tmp_path / "policies"
    ship_policy.main([str(ckpt), "--stage", "1", "--card", "cpu", "--root", str(root),
                      "--vae-from", str(repo / "resources/policies/go2_mbc/stage1.pt")])
    out = torch.load(root / "go2_mbc" / "stage1.pt", weights_only=False)
    assert all(torch.equal(out["vae_state_dict"][k], shipped["vae_state_dict"][k]) for k in shipped["vae_state_dict"])
    assert out["vae_tau"] == shipped["vae_tau"] and out["vae_iter"] == shipped.get("vae_iter", shipped["iter"])
    assert all(torch.equal(out["actor_state_dict"][k], tuned["actor_state_dict"][k].half())
               for k in tuned["actor_state_dict"])  # the fine-tune's blind agent
    manifest = json.loads((root / "go2_mbc" / "manifest.json").read_text())["stage1"]
    assert manifest["iterations"] == shipped["iter"] + 10 and manifest["tau"] == shipped["vae_tau"]
    with pytest.raises(SystemExit):
        ship_policy.main([str(ckpt), "--stage", "2", "--card", "cpu", "--root", str(root), "--vae-from", str(ckpt)])
    assert "--vae-from is for a stage-1 file" in capsys.readouterr().err


def test_a_stage2_file_refuses_a_stage1_file_whose_vae_was_replaced(tmp_path):
    repo = Path(__file__).resolve().parents[1]
    stage1 = torch.load(repo / "resources/policies/go2_mbc/stage1.pt", weights_only=False)
    linked = torch.load(repo / "resources/policies/go2_mbc/stage2.pt", weights_only=False)
    (tmp_path / "s1.pt").write_bytes((repo / "resources/policies/go2_mbc/stage1.pt").read_bytes())
    state = {**linked, "vae_from": str(tmp_path / "s1.pt"), "vae_sha": vae_fingerprint(stage1["vae_state_dict"])}
    torch.save(state, tmp_path / "s2.pt")
    assert "vae_state_dict" in load_checkpoint(tmp_path / "s2.pt")  # the VAE it shipped with
    torch.save({**stage1, "vae_state_dict": {k: v + 1 for k, v in stage1["vae_state_dict"].items()}}, tmp_path / "s1.pt")
    with pytest.raises(ValueError, match="now holds another VAE.*git checkout --.*--vae-from"):
        load_checkpoint(tmp_path / "s2.pt")
