"""Which familiarity statistic lets the perception gate separate stage-1 terrain from new terrain (CPU study).

Fresh height-map VAEs (the stage-1 architecture, mbc_rl/modules/heightmap_vae.py) are trained on stage-1 maps sampled
from the terrain with no robot: random points over every tile of `configs.terrain.stage1()` (all difficulty rows),
random headings, the base at `nominal_height` above the ground below it, maps from `envs.heightmap.HeightMapSensor`
with the training noise on (one fresh draw of `HeightNoiseCfg` per map: base-z offset, clipped Gaussian, spikes; the
10 Hz hold does not matter for independent maps). Statistics, each with its own tau = the largest value over
held-out stage-1 maps (p99.9 reported too):

  (a) E on the noisy map, VAE trained on noisy maps: what the code does today;
  (b) the same VAE, a spike-robust E: mean of the per-point squared errors after dropping the largest 10 % of the
      247 points (a 10 % trimmed mean; the spikes hit 5 % of the points);
  (c) a denoising VAE (noisy map in, clean map as the target) and E against the clean map: the clean map exists only
      in simulation, so (c) cannot run on a robot;
  (d) a VAE trained on clean maps, E on the clean map: the perfect-sensor reference;
  (e) extra, no VAE: the tallest edge in view, the largest |height difference| between neighbouring points of the noisy
      map after a 3x3 median filter (which removes isolated spikes and keeps edges); tau in metres;
  (a+e) extra: familiar only where (a) and (e) both read familiar.

Evaluation: maps at random points and headings over a grid of one column per terrain type, rows at difficulty 0, 0.5
and 1 (as scripts/gate_check.py), paired clean/noisy maps of the same points. Per type the familiar share (value <= tau)
of all maps and of the maps "with the feature in view": for pit, highland, gap and pillars at least `--feature-points`
(5) of the 247 map points lie on the tile's feature (ground |z| >= 0.05 m on the map's own tile column: the trench,
band, gap or pillar; those tiles are at 0 elsewhere); for the stage-1 types (and flat) the clean map's height spread
max - min >= 0.1 m (their harder maps: risers, box edges or steep slope in view; discrete boxes are at most 0.18 m,
so a 0.2 m spread is rare there). The JSON also holds the earlier study's subset, clean spread >= 0.2 m, for every type. The issue's bar: >= 0.9 familiar on
slope, stairs and discrete, <= 0.2 on gap, pit, highland and pillars.

    OMP_NUM_THREADS=1 python scripts/gate_study.py --out out/gate_study.json

Prints Markdown tables and writes everything (training curves, taus, per-type and per-row shares) to --out.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time

import torch
import torch.nn as nn

from configs.terrain import TERRAIN_TYPES, HeightMapCfg, HeightNoiseCfg, TerrainCfg, stage1
from envs.heightmap import HeightMapSensor, TerrainHeightSampler
from envs.terrain import Terrain
from mbc_rl.modules.heightmap_edges import tallest_edge
from mbc_rl.modules.heightmap_vae import HeightmapVAE

STAGE1_TYPES = ("slope", "stairs_up", "stairs_down", "discrete")  # configs.terrain.STAGE1_MIX
NEW_TYPES = ("pit", "highland", "gap", "pillars")  # what the gate must flag
STATS = ("a", "b", "c", "d", "e", "a+e")  # "a+e": familiar only where (a) and (e) both pass
STAT_NAMES = {
    "a": "E, noisy map (today)",
    "b": "trimmed E (drop top 10 % points), noisy map",
    "c": "denoising VAE, E vs clean map (sim only)",
    "d": "clean-trained VAE, E on clean map (perfect sensor)",
    "e": "extra, no VAE: largest neighbour step of the 3x3-median-filtered noisy map [m]",
    "a+e": "extra: (a) and (e) both familiar",
}
FEATURE_Z = 0.05  # m: a point of a pit/highland/gap/pillars tile with |ground| >= this lies on the feature
SPREAD_M = 0.1  # m: a stage-1 (or flat) map "with the feature in view" has a clean height spread >= this
SPREAD_WIDE_M = 0.2  # m: the earlier study's subset (docs/experiments/2026-12-18_gate_familiarity.md), JSON only


# ---------------------------------------------------------------- maps

def paired_maps(sensor: HeightMapSensor, base: torch.Tensor, yaw: torch.Tensor, chunk: int = 20000):
    """(clean, noisy, ground) maps [N, P] of the same points: `HeightMapSensor.compute` without and with one noise
    draw, sharing the terrain look-up (the clean map is checked against `compute(noisy=False)` in `main`)."""
    c, clean, noisy, grounds = sensor.cfg, [], [], []
    for b, y in zip(base.split(chunk), yaw.split(chunk)):
        ground = sensor.sampler.heights(sensor.points_world(b, y))
        base_z = b[:, 2]
        clean.append(((base_z[:, None] - ground - c.nominal_height).clamp(-c.clip, c.clip) * c.scale))
        nz, ng = sensor.noise.perturb(base_z, ground)
        noisy.append(((nz[:, None] - ng - c.nominal_height).clamp(-c.clip, c.clip) * c.scale))
        grounds.append(ground)
    return torch.cat(clean), torch.cat(noisy), torch.cat(grounds)


def random_bases(sampler: TerrainHeightSampler, x_range, y_range, n: int, gen: torch.Generator, nominal: float):
    """Bases [n, 3] uniform over the box x_range x y_range, z = ground below + nominal height; yaw [n] uniform."""
    u = torch.rand(n, 3, generator=gen)
    xy = torch.stack([x_range[0] + (x_range[1] - x_range[0]) * u[:, 0],
                      y_range[0] + (y_range[1] - y_range[0]) * u[:, 1]], dim=1)
    yaw = (2 * u[:, 2] - 1) * torch.pi
    return torch.cat([xy, (sampler.heights(xy) + nominal)[:, None]], dim=1), yaw


# ---------------------------------------------------------------- VAE

def train_vae(inputs: torch.Tensor, targets: torch.Tensor, held_in: torch.Tensor, held_tgt: torch.Tensor,
              epochs: int, lr: float, lr_final: float, final_frac: float, batch: int, kl_weight: float,
              seed: int, label: str) -> tuple[HeightmapVAE, list[dict]]:
    """The stage-1 VAE, its loss (per-point MSE + kl_weight x KL per map) with `targets` as the reconstruction target
    (targets = inputs: a plain VAE; clean targets: a denoising one); Adam, grad-norm clip 1 (as HeightmapVAETrainer);
    lr drops to lr_final for the last final_frac of the epochs. Returns the VAE and per-epoch numbers."""
    torch.manual_seed(seed)
    vae = HeightmapVAE(inputs.shape[1])
    opt = torch.optim.Adam(vae.parameters(), lr=lr)
    gen = torch.Generator().manual_seed(seed)
    history = []
    for epoch in range(epochs):
        for group in opt.param_groups:
            group["lr"] = lr_final if epoch >= math.ceil(epochs * (1 - final_frac)) else lr
        vae.train()
        rec_sum, kl_sum, steps, t0 = 0.0, 0.0, 0, time.time()
        for idx in torch.randperm(inputs.shape[0], generator=gen).split(batch):
            h_hat, mu, log_var = vae(inputs[idx])
            recon = (h_hat - targets[idx]).pow(2).mean()
            kl = (-0.5 * (1.0 + log_var - mu.pow(2) - log_var.exp()).sum(dim=-1)).mean()
            loss = recon + kl_weight * kl
            opt.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(vae.parameters(), 1.0)
            opt.step()
            rec_sum, kl_sum, steps = rec_sum + recon.item(), kl_sum + kl.item(), steps + 1
        held = point_errors(vae, held_in, held_tgt).mean().item()
        row = {"epoch": epoch + 1, "lr": opt.param_groups[0]["lr"], "train_recon": rec_sum / steps,
               "train_kl": kl_sum / steps, "holdout_E_mean": held, "seconds": time.time() - t0}
        history.append(row)
        print(f"[{label}] epoch {epoch + 1:3d} lr {row['lr']:.0e} recon {row['train_recon']:.5f} "
              f"kl {row['train_kl']:6.1f} held-out E {held:.5f} ({row['seconds']:.1f} s)", flush=True)
    vae.eval()
    return vae, history


@torch.no_grad()
def point_errors(vae: HeightmapVAE, inputs: torch.Tensor, targets: torch.Tensor, chunk: int = 20000) -> torch.Tensor:
    """Squared errors [N, P] of the posterior-mean reconstruction of `inputs` against `targets`."""
    vae.eval()
    out = []
    for x, t in zip(inputs.split(chunk), targets.split(chunk)):
        mu, _ = vae.encode(x)
        out.append((vae.decode(mu) - t).pow(2))
    return torch.cat(out)


def trimmed_mean(sq: torch.Tensor, drop: float) -> torch.Tensor:
    """Mean of each row's smallest (1 - drop) share of the values: the largest round(drop x P) are dropped."""
    keep = sq.shape[1] - int(round(drop * sq.shape[1]))
    return sq.sort(dim=1).values[:, :keep].mean(dim=1)


def familiar(vals: dict[str, torch.Tensor], taus: dict, tau_key: str) -> dict[str, torch.Tensor]:
    """Per-map familiar masks [N] for every entry of STATS: value <= its tau (taus[k][tau_key]); "x+y" = both."""
    return {k: torch.stack([vals[s] <= taus[s][tau_key] for s in k.split("+")]).all(dim=0) for k in STATS}


def statistics(vaes: dict, clean: torch.Tensor, noisy: torch.Tensor, drop: float, nx: int, ny: int
               ) -> dict[str, torch.Tensor]:
    """Per-map values [N] of (a)-(e): larger = less familiar."""
    sq_noisy = point_errors(vaes["noisy"], noisy, noisy)
    return {"a": sq_noisy.mean(dim=1), "b": trimmed_mean(sq_noisy, drop),
            "c": point_errors(vaes["denoise"], noisy, clean).mean(dim=1),
            "d": point_errors(vaes["clean"], clean, clean).mean(dim=1),
            "e": tallest_edge(noisy, (nx, ny))}  # the gate's edge test


# ---------------------------------------------------------------- study

def feature_mask(terrain: Terrain, sensor: HeightMapSensor, base, yaw, ground, col: int, kind: str,
                 clean: torch.Tensor, min_points: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(in view [N], feature points per map [N]). New types: >= min_points map points on the feature (|ground| >=
    FEATURE_Z on the map's own column, inside the grid); stage-1 types and flat: clean spread >= SPREAD_M."""
    L = terrain.cfg.tile_size
    pts = sensor.points_world(base, yaw)
    on_col = (torch.floor(pts[..., 1] / L) == col) & (pts[..., 0] >= 0) & (pts[..., 0] < terrain.num_rows * L)
    count = (on_col & (ground.abs() >= FEATURE_Z)).sum(dim=1)
    if kind in NEW_TYPES:
        return count >= min_points, count
    return (clean.max(dim=1).values - clean.min(dim=1).values) >= SPREAD_M, count


def run(args) -> dict:
    t_start = time.time()
    noise = HeightNoiseCfg()  # training noise, every component on
    hm = HeightMapCfg()

    # stage-1 training terrain and maps
    cfg = stage1()
    cfg.seed = args.terrain_seed
    train_terrain = Terrain(cfg)
    sampler = TerrainHeightSampler(train_terrain, "cpu")
    L = cfg.tile_size
    xr, yr = (0.0, cfg.num_rows * L), (0.0, cfg.num_cols * L)
    sensor = HeightMapSensor(hm, sampler, 1, "cpu", noise=noise, generator=torch.Generator().manual_seed(args.seed + 1))
    gen = torch.Generator().manual_seed(args.seed)
    base, yaw = random_bases(sampler, xr, yr, args.train_maps + args.holdout_maps, gen, hm.nominal_height)
    check = sensor.compute(base[:256], yaw[:256], noisy=False)
    clean, noisy, _ = paired_maps(sensor, base, yaw)
    assert torch.equal(check, clean[:256]), "paired_maps' clean map differs from HeightMapSensor.compute"
    n_tr = args.train_maps
    tr_c, tr_n, ho_c, ho_n = clean[:n_tr], noisy[:n_tr], clean[n_tr:], noisy[n_tr:]
    nx, ny = sensor.nx, sensor.ny  # 19 x 13, x (forward) the slow axis
    t_maps = time.time() - t_start
    print(f"stage-1 maps: {n_tr} train, {args.holdout_maps} held out ({t_maps:.0f} s); columns "
          f"{dict((k, train_terrain.tile_names[0].count(k)) for k in STAGE1_TYPES)}", flush=True)
    del train_terrain, sampler, sensor  # the 0.02 m grid of the 80 x 160 m field is ~0.4 GB

    common = dict(epochs=args.epochs, lr=args.lr, lr_final=args.lr_final, final_frac=args.final_frac,
                  batch=args.batch, kl_weight=args.kl_weight)
    vaes, curves = {}, {}
    for i, (name, x, y, hx, hy) in enumerate((("noisy", tr_n, tr_n, ho_n, ho_n), ("denoise", tr_n, tr_c, ho_n, ho_c),
                                              ("clean", tr_c, tr_c, ho_c, ho_c))):
        vaes[name], curves[name] = train_vae(x, y, hx, hy, seed=args.seed + 10 + i, label=name, **common)
    t_train = time.time() - t_start - t_maps

    held = statistics(vaes, ho_c, ho_n, args.drop, nx, ny)
    taus = {k: {"max": v.max().item(), "p999": v.quantile(0.999).item(), "p99": v.quantile(0.99).item(),
                "median": v.median().item()} for k, v in held.items()}

    # all-types evaluation grid (as scripts/gate_check.py)
    ev_terrain = Terrain(TerrainCfg(mix={k: 1.0 for k in TERRAIN_TYPES}, num_rows=3, num_cols=len(TERRAIN_TYPES),
                                    border_size=2.0, seed=args.terrain_seed))
    ev_sampler = TerrainHeightSampler(ev_terrain, "cpu")
    ev_sensor = HeightMapSensor(hm, ev_sampler, 1, "cpu", noise=noise,
                                generator=torch.Generator().manual_seed(args.seed + 3))
    ev_gen = torch.Generator().manual_seed(args.seed + 2)
    types = {}
    for col, kind in enumerate(ev_terrain.tile_names[0]):
        b, y = random_bases(ev_sampler, (0.0, ev_terrain.num_rows * L), (col * L, (col + 1) * L), args.eval_maps,
                            ev_gen, hm.nominal_height)
        c, n, ground = paired_maps(ev_sensor, b, y)
        vals = statistics(vaes, c, n, args.drop, nx, ny)
        spread = c.max(dim=1).values - c.min(dim=1).values
        in_view, count = feature_mask(ev_terrain, ev_sensor, b, y, ground, col, kind, c, args.feature_points)
        row_idx = torch.floor(b[:, 0] / L).long().clamp(0, ev_terrain.num_rows - 1)
        entry = {"stage1": kind in STAGE1_TYPES, "maps": args.eval_maps, "in_view_maps": int(in_view.sum()),
                 "in_view_def": (f">= {args.feature_points} points on the feature" if kind in NEW_TYPES
                                 else f"clean spread >= {SPREAD_M} m"), "all": {}, "in_view": {},
                 f"spread_{SPREAD_WIDE_M}": {}, "by_row": {}}
        fam = {tk: familiar(vals, taus, tk) for tk in ("max", "p999")}
        for k in STATS:
            for subset, m in (("all", torch.ones_like(in_view)), ("in_view", in_view),
                              (f"spread_{SPREAD_WIDE_M}", spread >= SPREAD_WIDE_M)):
                share = {tk: fam[tk][k][m].float().mean().item() if m.any() else None for tk in fam}
                entry[subset][k] = {"familiar": share["max"], "familiar_p999": share["p999"]}
                if k in vals:
                    entry[subset][k]["median"] = vals[k][m].median().item() if m.any() else None
            for r in range(ev_terrain.num_rows):
                m = in_view & (row_idx == r)
                d = entry["by_row"].setdefault(str(r), {"difficulty": float(ev_terrain.tile_difficulty[r, col]),
                                                        "params": {pk: pv for pk, pv in ev_terrain.tile_params[r][col].items()
                                                                   if isinstance(pv, (int, float))},
                                                        "in_view_maps": int(m.sum())})
                d[k] = fam["max"][k][m].float().mean().item() if m.any() else None
        types[kind] = entry
    return {"args": vars(args), "stats": STAT_NAMES, "tau": taus, "curves": curves, "types": types,
            "seconds": {"maps": t_maps, "train": t_train, "total": time.time() - t_start}}


def fmt(x) -> str:
    return "-" if x is None else f"{x:.2f}"


def tables(res: dict) -> str:
    t, lines, ks = res["tau"], [], " | ".join(f"({k})" for k in STATS)
    sep = "|---" * len(STATS)
    lines.append("| statistic | tau = held-out max | held-out p99.9 | held-out median |")
    lines.append("|---|---|---|---|")
    for k in t:
        lines.append(f"| ({k}) {STAT_NAMES[k]} | {t[k]['max']:.4f} | {t[k]['p999']:.4f} | {t[k]['median']:.4f} |")
    for tau_key, label in (("familiar", "held-out max"), ("familiar_p999", "held-out p99.9")):
        lines += ["", f"Familiar share (value <= tau = {label}): all maps, then maps with the feature in view:", ""]
        lines.append(f"| type | bar | all: {ks} | in view: maps | {ks} |")
        lines.append(f"|---|---{sep}|---{sep}|")
        for kind, e in res["types"].items():
            bar = ">= 0.9" if kind in STAGE1_TYPES else ("<= 0.2" if kind in NEW_TYPES else "-")
            a = " | ".join(fmt(e["all"][k][tau_key]) for k in STATS)
            v = " | ".join(fmt(e["in_view"][k][tau_key]) for k in STATS)
            lines.append(f"| {kind} | {bar} | {a} | {e['in_view_maps']} | {v} |")
    lines += ["", "New types, feature in view, per difficulty row (familiar share at tau = held-out max):", ""]
    lines.append(f"| type | row | difficulty | feature | maps | {ks} |")
    lines.append(f"|---|---|---|---|---{sep}|")
    for kind in NEW_TYPES:
        for r, d in res["types"][kind]["by_row"].items():
            key = {"pit": "depth", "highland": "height", "gap": "width", "pillars": "size"}[kind]
            vals = " | ".join(fmt(d[k]) for k in STATS)
            lines.append(f"| {kind} | {r} | {d['difficulty']:.1f} | {key} {d['params'][key]:.2f} m | "
                         f"{d['in_view_maps']} | {vals} |")
    lines.append("")
    lines.append("VAE training (train recon = per-point MSE vs its target, held-out E = mean over held-out maps):")
    lines.append("")
    lines.append("| VAE | epoch 1 recon | last recon | last KL | held-out E, epoch 1 / half / last |")
    lines.append("|---|---|---|---|---|")
    for name, c in res["curves"].items():
        h = c[len(c) // 2 - 1]
        lines.append(f"| {name} | {c[0]['train_recon']:.5f} | {c[-1]['train_recon']:.5f} | {c[-1]['train_kl']:.1f} | "
                     f"{c[0]['holdout_E_mean']:.5f} / {h['holdout_E_mean']:.5f} / {c[-1]['holdout_E_mean']:.5f} |")
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--train-maps", type=int, default=200000, help="stage-1 training maps")
    p.add_argument("--holdout-maps", type=int, default=50000, help="held-out stage-1 maps (tau), as the trainer's buffer")
    p.add_argument("--eval-maps", type=int, default=4000, help="maps per type on the evaluation grid")
    p.add_argument("--epochs", type=int, default=24)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--lr-final", type=float, default=1e-4, help="Adam rate for the last --final-frac of the epochs")
    p.add_argument("--final-frac", type=float, default=0.25)
    p.add_argument("--batch", type=int, default=4096)
    p.add_argument("--kl-weight", type=float, default=1e-4)
    p.add_argument("--drop", type=float, default=0.1, help="share of the largest point errors (b) drops")
    p.add_argument("--feature-points", type=int, default=5, help="map points on a new type's feature to count as in view")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--terrain-seed", type=int, default=0)
    p.add_argument("--out", default="out/gate_study.json")
    args = p.parse_args()
    torch.set_num_threads(1)
    res = run(args)
    print()
    print(tables(res))
    print(f"\nwall time {res['seconds']['total']:.0f} s (maps {res['seconds']['maps']:.0f} s, "
          f"training {res['seconds']['train']:.0f} s)")
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(res, f, indent=1)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
