"""Offline training from bags (trainer_node --bags): msg_bridge.bag reads them, mpr_ros.offline fits.

Neither the core (it never imports msg_bridge) nor msg_bridge (it never imports the learner) can hold the
join of the two, so it sits with the nodes. It imports no node and no rclpy of its own (msg_bridge.bag
deserializes through rclpy's serialization, no node or context), so a tool or a test trains from bags
without a graph. trainer_node's docstring describes the command.
"""
from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Callable, Sequence

from msg_bridge.bag import expand, load_episodes, read_spec
from msg_bridge.errors import BagError
from mpr_ros.envs import check_spec, describe_spec, env_spec, resolve_spec, spec_dict
from mpr_ros.fit import FitConfig, action_sizes
from mpr_ros.offline import SpecGroup, choose_spec, fit_and_write, group_specs, output_paths, \
    starting_checkpoint


def bag_specs(paths: Sequence, namespace: str | None = None
              ) -> tuple[list[SpecGroup], list[tuple[Path, str]]]:
    """The bags under paths grouped by spec, and the bags that could not be read ([(path, problem)]).

    A bag's spec is its env_spec topic's; a bag without one (recorded before the topic existed) takes the
    registered description of its episode events' env."""
    specs, failures = [], []
    for path in expand(paths):
        try:
            found = read_spec(path, namespace)
            if found.spec is not None:
                spec = check_spec(found.spec)
            elif found.env is not None:
                spec = spec_dict(env_spec(found.env), [])
            else:
                raise ValueError(f"{path}: no env_spec and no episode event: nothing says which env it holds")
        except (BagError, OSError, ValueError) as e:  # SpecError is a ValueError
            failures.append((path, str(e)))
            continue
        specs.append((path, spec))
    return group_specs(specs), failures


def fit_from_bags(paths: Sequence, output: Path, config: FitConfig, start=None, env: str | None = None,
                  opponents: str = "train", namespace: str | None = None, overwrite: bool = False,
                  log: Callable[[str], None] = print, spec_name: str | None = None,
                  default_start: bool = False, representation_only: bool = False) -> dict:
    """Offline training: bags -> spec -> episodes -> fit.fit -> checkpoint + JSON report.

    The env is the one the bags' specs describe (bag_specs, choose_spec): ``spec_name`` (or ``env``) picks
    one when they hold several. start: a checkpoint path, (tensors, metadata), or None (a fresh phi; with
    default_start, the env's shipped checkpoint when it has one); a start of another spec is refused naming
    both. representation_only: write no policy weights (write_checkpoint). Returns the report; ValueError
    when no bag gives episodes of at least two of the requested labels, or when output exists.
    """
    if env is not None and spec_name is not None and env != spec_name:
        raise ValueError(f"env {env!r} and spec {spec_name!r} name different envs; give one")
    output, report_path = output_paths(output, overwrite)
    groups, unreadable = bag_specs(paths, namespace)
    for path, problem in unreadable:
        log(f"skipped bag {path}: {problem}")
    group, others = choose_spec(groups, spec_name or env)
    for other in others:
        for path in other.bags:
            log(f"skipped bag {path}: of env spec {describe_spec(other.spec)}, not the chosen "
                f"{group.spec['name']!r}")
    spec = resolve_spec(group.spec)
    log(f"env spec {describe_spec(group.spec)}"
        f"{'' if spec.simulator is not None else ' (known from the bags only)'}")
    start = starting_checkpoint(spec, group, start, default_start, log)
    found = load_episodes(group.bags, env=spec.name, obs_labels=spec.obs_labels, namespace=namespace,
                          joint_action_labels=spec.joint_action_labels, action_sizes=action_sizes(spec))
    for bag in found.bags:
        log(f"bag {bag.describe()}")
    for path, problem in found.failures:
        log(f"skipped bag {path}: {problem}")
    skipped = unreadable + found.failures + [(p, f"of env spec {describe_spec(g.spec)}") for g in others
                                             for p in g.bags]
    sources = [{"path": str(b.path), "episodes": len(b.episodes), "namespaces": list(b.namespaces),
                "sources": b.sources,
                "labels": dict(Counter(e.label for e in b.episodes)), "counters": b.counters,
                "warnings": b.warnings} for b in found.bags]
    return fit_and_write(found.episodes, spec, output, report_path, config, start, opponents, sources,
                         skipped, log, overwrite, representation_only)
