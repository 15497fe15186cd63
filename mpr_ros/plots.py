"""The study's pictures: learning curves, joint-action heatmaps (Appendix A), MDS of representations.

Each reads what the runs wrote into the results folder, so plots can be redrawn without training.
"""
from __future__ import annotations

import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display on these machines
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from sklearn.manifold import MDS  # noqa: E402

from mpr_ros.envs import env_spec  # noqa: E402


def _runs(out: Path, cfg, method: str):
    for seed in cfg.seeds:
        folder = out / "runs" / method / f"seed_{seed}"
        if (folder / "result.json").exists():
            yield seed, folder


def _read_metrics(path: Path) -> tuple[np.ndarray, np.ndarray]:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return (np.array([int(r["step"]) for r in rows]),
            np.array([float(r["test_return_ma"]) for r in rows]))


def learning_curves(out: Path, cfg) -> None:
    """Moving average of test returns against the test opponent: mean and std band over seeds."""
    fig, ax = plt.subplots(figsize=(6, 4))
    for method in cfg.methods:
        curves = [_read_metrics(folder / "metrics.csv") for _, folder in _runs(out, cfg, method)]
        if not curves:
            continue
        n = min(len(c[0]) for c in curves)
        steps = curves[0][0][:n]
        values = np.stack([c[1][:n] for c in curves])
        mean, std = values.mean(0), values.std(0)
        ax.plot(steps, mean, label=f"{method} ({len(curves)} seeds)")
        ax.fill_between(steps, mean - std, mean + std, alpha=0.2)
    ax.set_xlabel("training steps")
    ax.set_ylabel(f"test return (moving average of {cfg.moving_average} tests)")
    ax.set_title(f"{cfg.env}: {_test_label(cfg)}")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=120)
    plt.close(fig)


def _opponent_label(cfg, o) -> str:
    """How the pictures name an opponent of cfg's env (its description's opponent_label)."""
    return env_spec(cfg.env).opponent_label(o)


def _test_label(cfg) -> str:
    return env_spec(cfg.env).test_label(cfg)


def _first_analysis(out: Path, cfg, key: str, prefer: tuple[str, ...]):
    for method in (*prefer, *cfg.methods):
        if method not in cfg.methods:
            continue
        for seed, folder in _runs(out, cfg, method):
            if not (folder / "analysis.npz").exists():  # not committed: a run finished on another machine
                continue
            with np.load(folder / "analysis.npz", allow_pickle=False) as a:
                if key in a.files:
                    return method, seed, {k: a[k] for k in a.files}
    return None


def heatmaps(out: Path, cfg) -> None:
    """The initial joint-action frequencies against each training opponent (Appendix A, Figure 5)."""
    found = _first_analysis(out, cfg, "initial_tables", ())
    if found is None:
        return
    method, seed, a = found
    tables = a["initial_tables"]
    fig, axes = plt.subplots(1, len(tables), figsize=(3.2 * len(tables), 3.2))
    for ax, table, d in zip(np.atleast_1d(axes), tables, cfg.train_opponents):
        freq = table / table.sum()
        ax.imshow(freq, cmap="viridis")
        if freq.size <= 36:  # numbers fit in Push's 6 x 6 cells, not in Football's 12 x 11
            for (i, j), v in np.ndenumerate(freq):
                ax.text(j, i, f"{v:.3f}", ha="center", va="center", fontsize=6, color="w")
        ax.set_title(_opponent_label(cfg, d))
        ax.set_xlabel("opponent action")
        ax.set_ylabel("ego action (uniformly random)")
    fig.suptitle(f"initial joint-action frequencies ({method}, seed {seed})")
    fig.tight_layout()
    fig.savefig(out / "heatmaps.png", dpi=120)
    plt.close(fig)


def mds(out: Path, cfg) -> dict | None:
    """MDS (2-d) of phi's representations in the last 10 steps of episodes (paper Figure 4b).

    Training opponents from the final buffer, the test opponent from test episodes. Returns the
    centroid distances in representation space that say whether the test opponent lies between
    its neighbours.
    """
    found = _first_analysis(out, cfg, "z_train", ("dqn+mpr-nors", "dqn+mpr-rs"))
    if found is None:
        return None
    method, seed, a = found
    z_train, labels, z_test = a["z_train"], a["z_train_labels"], a["z_test"]
    d = z_train.shape[-1]
    points = np.concatenate([z_train.reshape(-1, d), z_test.reshape(-1, d)])
    point_labels = np.concatenate([np.repeat(labels, z_train.shape[1]), np.full(z_test[..., 0].size, -1)])
    mds_2d = MDS(n_components=2, init="classical_mds", random_state=0, normalized_stress="auto")
    xy = mds_2d.fit_transform(points)
    fig, ax = plt.subplots(figsize=(5, 4.5))
    for k, d_k in enumerate(cfg.train_opponents):
        sel = point_labels == k
        ax.scatter(xy[sel, 0], xy[sel, 1], s=8, label=f"d={d_k:g} (train)")
    sel = point_labels == -1
    ax.scatter(xy[sel, 0], xy[sel, 1], s=14, marker="x", c="k", label=f"d={cfg.test_opponent:g} (test)")
    ax.legend(fontsize=8)
    ax.set_title(f"MDS of phi, last 10 steps ({method}, seed {seed})", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "mds.png", dpi=120)
    plt.close(fig)
    test_centroid = z_test.reshape(-1, d).mean(0)
    return {f"d={d_k:g}": float(np.linalg.norm(z_train[labels == k].reshape(-1, d).mean(0) - test_centroid))
            for k, d_k in enumerate(cfg.train_opponents)}


def mds_keep(out: Path, cfg) -> dict | None:
    """MDS (2-d) of phi's episode-average representations against the training and unseen opponents of
    Keep (paper, Appendix "Visualization of Learned Representations in Keep") or Football, preferring
    PPO+MPR-RS as the paper does. Returns the distances between the opponents' centroids in
    representation space."""
    found = _first_analysis(out, cfg, "z_mds", ("ppo+mpr-rs", "ppo+mpr-nors"))
    if found is None:
        return None
    method, seed, a = found
    z, opponents = a["z_mds"], a["mds_opponents"]
    m, e, d = z.shape
    xy = MDS(n_components=2, init="classical_mds", random_state=0,
             normalized_stress="auto").fit_transform(z.reshape(-1, d))
    labels = [_opponent_label(cfg, o) for o in opponents]
    k = len(dict.fromkeys(cfg.train_opponents))  # Football's pi_0 appears once in the picture
    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    for i in range(m):
        pts = xy[i * e:(i + 1) * e]
        ax.scatter(pts[:, 0], pts[:, 1], s=12 if i < k else 22, marker="o" if i < k else "x",
                   label=f"{labels[i]} ({'train' if i < k else 'unseen'})")
    ax.legend(fontsize=7)
    ax.set_title(f"MDS of phi, episode averages ({method}, seed {seed})", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "mds.png", dpi=120)
    plt.close(fig)
    centroids = z.mean(axis=1)
    between = np.linalg.norm(centroids[:, None] - centroids[None], axis=-1)
    return {"method": method, "seed": seed, "opponents": labels,
            "centroid_distances": between.round(4).tolist(),
            "spread": np.linalg.norm(z - centroids[:, None], axis=-1).mean(axis=1).round(4).tolist()}
