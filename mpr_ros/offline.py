"""Offline training without ROS: from the specs and episodes that bags hold to a checkpoint and its report.

Reading the bags is msg_bridge.bag's (mpr_ros.nodes.bag_training joins the two, as trainer_node --bags
runs it); what is decided here needs no message type, so a test or a tool can drive it with episodes of its
own: which spec to fit when the bags hold several (``group_specs``, ``choose_spec``), which checkpoint phi
starts from (``starting_checkpoint``), which labels to fit on (``fit_labels``), and the fit, the checkpoint
and the JSON report (``fit_and_write``).
"""
from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

from mpr_ros.checkpoint import load_checkpoint
from mpr_ros.envs import checkpoint_spec, describe_spec, env_spec, spec_identity
from mpr_ros.episodes import Episode
from mpr_ros.fit import FitConfig, fit, nearest_labels, write_checkpoint


def fit_labels(env, opponents: str, found: Sequence[str]) -> list[str]:
    """'train' (the env's training opponents, labelled as its description labels them: Push's "d=0.1",
    Keep's "(45,1,0.5)"; an env known from its spec only: the spec's opponents, those of the bags' runs),
    'all' (every label in the bags) or a comma list of labels. env: a name or an EnvDescription."""
    if opponents == "all":
        return sorted(found)
    if opponents == "train":
        spec = env_spec(env) if isinstance(env, str) else env
        return list(dict.fromkeys(spec.opponent_label(o) for o in spec.train_opponents))
    return [x.strip() for x in opponents.split(",") if x.strip()]


@dataclass
class SpecGroup:
    """Bags of one spec identity (spec_identity): one env that phi can be fitted on."""

    spec: dict
    """The spec, its opponents the union of the bags'."""
    bags: list[Path]

    def describe(self) -> str:
        return f"{describe_spec(self.spec)} in {len(self.bags)} bag(s): {', '.join(map(str, self.bags))}"


def group_specs(specs: Sequence[tuple[Path, dict]]) -> list[SpecGroup]:
    """[(bag, its checked spec dict)] grouped by spec identity, in the order the bags come."""
    groups: dict[str, SpecGroup] = {}
    for path, spec in specs:
        key = json.dumps(spec_identity(spec), sort_keys=True)
        group = groups.setdefault(key, SpecGroup({**spec, "opponents": []}, []))
        group.spec["opponents"] = list(dict.fromkeys(group.spec["opponents"] + spec["opponents"]))
        group.bags.append(path)
    return list(groups.values())


def choose_spec(groups: list[SpecGroup], name: str | None) -> tuple[SpecGroup, list[SpecGroup]]:
    """(the group to fit, the groups left out): the only one, or the one named ``name``; ValueError naming
    each spec and its bags when that does not pick exactly one."""
    listing = "".join(f"\n  spec {g.describe()}" for g in groups)
    if not groups:
        raise ValueError("no bag could be read (each is listed with its problem above)")
    chosen = [g for g in groups if name is None or g.spec["name"] == name]
    if not chosen:
        raise ValueError(f"no bag holds env {name!r}; the bags hold:{listing}")
    if len(chosen) > 1:
        how = ("choose one with --spec NAME (-p spec:=NAME)" if name is None else
               f"several specs are named {name!r}: choose their bags by --namespace or by path")
        raise ValueError(f"the bags hold {len(chosen)} env specs; phi fits one:"
                         + "".join(f"\n  spec {g.describe()}" for g in chosen) + f"\n{how}")
    return chosen[0], [g for g in groups if g is not chosen[0]]


def output_paths(output: Path, overwrite: bool) -> tuple[Path, Path]:
    """(the checkpoint, its JSON report beside it), absolute; ValueError when either exists and not
    ``overwrite``: nothing is written over."""
    output = Path(output).absolute()
    report_path = output.with_suffix(".json")
    for p in (output, report_path):
        if p.exists() and not overwrite:
            raise ValueError(f"{p} exists; nothing is written over (choose another --output, or --overwrite)")
    return output, report_path


def starting_checkpoint(spec, group: SpecGroup, start, default_start: bool,
                        log: Callable[[str], None]) -> tuple[dict, dict] | None:
    """The (tensors, metadata) phi starts from: ``start`` (a path, a loaded checkpoint or None), with
    default_start the env's shipped checkpoint; ValueError for a start of another spec than the bags'."""
    if start is None and default_start:
        start = spec.shipped_checkpoint
        if start is None:
            log(f"env {spec.name!r} ships no checkpoint: phi starts fresh and the output is "
                f"representation-only (give --checkpoint <a {spec.name} checkpoint> for one that agent_node "
                f"loads)")
    if isinstance(start, (str, Path)):
        start = load_checkpoint(Path(start))
    if start is not None:
        start_spec = checkpoint_spec(start[1], "the starting checkpoint")
        if spec_identity(start_spec) != spec_identity(group.spec):
            raise ValueError(f"the starting checkpoint is of env spec {describe_spec(start_spec)}, the bags "
                             f"are of {describe_spec(group.spec)}; start from a checkpoint of the bags' env "
                             f"(or --fresh)")
    return start


def fit_and_write(episodes: Sequence[Episode], spec, output: Path, report_path: Path, config: FitConfig,
                  start, opponents: str, sources: list[dict], skipped: list[tuple[Path, str]],
                  log: Callable[[str], None], overwrite: bool = False,
                  representation_only: bool = False) -> dict:
    """Fit phi on the episodes of the ``opponents`` labels, report the nearest known opponent of the others,
    write the checkpoint and the JSON report; return the report.

    sources: the report's entry per bag the episodes came from; skipped: [(bag, problem)] of the bags left
    out. ValueError when the episodes hold fewer than two of the labels, or when output appeared meanwhile.
    """
    labels = fit_labels(spec, opponents, {e.label for e in episodes})
    train = [e for e in episodes if e.label in labels]
    held_out = [e for e in episodes if e.label not in labels]
    if len({e.label for e in train}) < 2:
        raise ValueError(f"the bags give {len(train)} episodes of the labels {labels} "
                         f"({dict(Counter(e.label for e in episodes))} in all); fitting needs two or more "
                         f"labels" + "".join(f"\n  skipped {p}: {m}" for p, m in skipped))
    log(f"fitting phi on {len(train)} episodes {dict(sorted(Counter(e.label for e in train).items()))} "
        f"for {config.epochs} epochs; {len(held_out)} episodes of other labels held out")

    def progress(epoch: int, loss: float, correlation: float) -> None:
        log(f"epoch {epoch}/{config.epochs}: loss {loss:.6f}, rank correlation with d2 {correlation:.3f}")

    result = fit(train, config, start=start, progress=progress, spec=spec)
    log(f"rank correlation of embedding distances with d2: {result.correlations[0]:.3f} before, "
        f"{result.correlations[-1]:.3f} after ({result.wall_s:.1f} s)")
    readout = {}
    for label in sorted({e.label for e in held_out}):
        nearest = Counter(nearest_labels(result, [e for e in held_out if e.label == label]))
        readout[label] = dict(nearest.most_common())
        log(f"held-out episodes vs {label}: nearest known opponent {readout[label]}")
    if output.exists() and not overwrite:  # appeared while fitting
        raise ValueError(f"{output} appeared while fitting; nothing is written over")
    written = write_checkpoint(output, result, env=spec.name, obs_labels=spec.obs_labels,
                               representation_only=representation_only)
    metadata = load_checkpoint(written)[1]
    report = {
        "checkpoint": str(written), "env": spec.name, "spec": metadata["spec"],
        "representation_only": bool(metadata.get("representation_only")), "opponents": labels,
        "config": result.report()["config"], "bags": sources,
        "skipped": [{"path": str(p), "problem": m} for p, m in skipped],
        "d2": {"labels": result.labels, "matrix": result.d2.tolist()},
        "losses": result.losses, "eval_losses": result.eval_losses, "correlations": result.correlations,
        "held_out_nearest": readout, "fit_s": result.wall_s,
    }
    tmp = report_path.with_name(f".{report_path.name}.tmp")
    tmp.write_text(json.dumps(report, indent=1) + "\n")
    tmp.replace(report_path)
    log(f"wrote {written}{' (representation-only)' if report['representation_only'] else ''} and "
        f"{report_path}")
    return report
