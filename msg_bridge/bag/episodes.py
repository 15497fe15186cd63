"""Episodes from bags: the topic contract read back through the online trainer's EpisodeAssembler.

    found = load_episodes(["bags/"], env="push", obs_labels=spec.obs_labels)
    found.episodes      # mpr_ros.episodes.Episode: observations o_0..o_T, joint actions, label, return
    found.failures      # [(path, message)]: bags that could not be used, each named with its problem
    found.bags          # per bag: episodes, counters of what was dropped and why, recovery of each file
    found.bags[0].spec  # the env's spec the bag carries on its env_spec topic (a dict), or None
    read_spec(path)     # BagSpec(path, namespaces, spec, env) from a bag's first messages, no full pass

A bag needs, in a namespace, the contract's ``observation`` and ``joint_action``
(std_msgs/Float64MultiArray, ``data = [episode, step, values...]`` with a layout label naming them) and
``episode`` (diagnostic_msgs/DiagnosticStatus episode_start / episode_end). Nothing else is assumed: not the
writer (ours, rosbags, ``ros2 bag record``), not the namespace (found from the topic names), not the order of
the messages in the file (they are taken in publish-time order). Paths may be bag directories, bare .mcap
files, or folders searched for both.

A fleet's bag (the recorder's ``namespaces``) holds the contract in several namespaces, one per source: every
one of them is read (``namespace`` picks one), and episodes are assembled per (namespace, episode), so the
bridges' overlapping episode ids stay apart. Each episode's ``source`` is what its events name (the bridge's
``source``), or, for events recorded before they named one, the namespace.

A bag recorded from a graph whose bridge publishes the latched ``env_spec`` topic (every recorder of the
contract's topics takes it: ours, ``ros2 bag record``) describes itself: ``spec`` is that message's dict
(contract.parse_env_spec; its fields are checked by mpr_ros.envs.check_spec). A bag without it (recorded
before the topic existed, e.g. bags/ in the repo) has ``spec`` None; ``env`` (the episode events' env name)
then names its registered description.
"""
from __future__ import annotations

import dataclasses
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

from msg_bridge.bag.reader import BagReader, Recovery
from msg_bridge.bag.schema import full_type
from msg_bridge.contract import (EPISODE_START, parse_env_spec, parse_episode_event, step_labels,
                                 unpack_step_cdr)
from msg_bridge.errors import BagError, ContractError
from mpr_ros.episodes import EpisodeAssembler

FLOAT_ARRAY = "std_msgs/msg/Float64MultiArray"
STATUS = "diagnostic_msgs/msg/DiagnosticStatus"
ROLES = {"observation": FLOAT_ARRAY, "joint_action": FLOAT_ARRAY, "episode": STATUS}
"""Topic (last name component) -> contract type: what an episode is made of."""
JOINT_ACTION_LABELS = ("ego_action", "opponent_action")
SPEC_TOPIC, SPEC_TYPE = "env_spec", "std_msgs/msg/String"


@dataclass
class BagEpisodes:
    """What one bag gave."""

    path: Path
    episodes: list = field(default_factory=list)
    namespaces: tuple[str, ...] = ()
    sources: dict = field(default_factory=dict)
    """namespace -> the source its episode events name (the namespace itself for events without one)."""
    obs_labels: tuple[str, ...] = ()
    counters: dict = field(default_factory=dict)
    """Episode events, messages and rejections by reason (the assembler's names)."""
    recovery: list[Recovery] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    spec: dict | None = None
    """The env spec on the bag's env_spec topic; None for a bag without one."""
    env: str | None = None
    """The env name of the bag's first episode event."""

    def describe(self) -> str:
        labels = Counter(e.label for e in self.episodes)
        where = ", ".join(f"{ns or '/'}*" for ns in self.namespaces)
        text = (f"{self.path}: {len(self.episodes)} episodes "
                f"({', '.join(f'{k} {v}' for k, v in sorted(labels.items()))}) on {where}")
        return text + "".join(f"\n  warning: {w}" for w in self.warnings)


@dataclass
class EpisodeSet:
    bags: list[BagEpisodes] = field(default_factory=list)
    failures: list[tuple[Path, str]] = field(default_factory=list)

    @property
    def episodes(self) -> list:
        return [e for b in self.bags for e in b.episodes]


def _is_bag_dir(path: Path) -> bool:
    return (path / "metadata.yaml").is_file() or any(path.glob(f"{path.name}_*.mcap"))


def expand(paths: Iterable) -> list[Path]:
    """Bags under the given paths: bag directories, bare .mcap files, folders searched for both."""
    out = []
    for p in map(Path, paths):
        if p.is_file() or not p.exists() or _is_bag_dir(p):
            out.append(p)
            continue
        found = sorted(q for q in p.iterdir() if q.suffix == ".mcap" and q.is_file())
        found += [b for q in sorted(p.iterdir()) if q.is_dir() for b in expand([q])]
        out.extend(found if found else [p])
    return out


def find_namespaces(topics: dict, namespace: str | None, where: Path) -> list[str]:
    """The namespaces holding every contract topic (``namespace``: that one); BagError naming what is there
    when none does."""
    if namespace is not None:
        return [namespace.rstrip("/")]
    candidates = {name.rsplit("/", 1)[0] for name in topics if name.rsplit("/", 1)[-1] in ROLES}
    full = sorted(ns for ns in candidates if all(f"{ns}/{role}" in topics for role in ROLES))
    if not full:
        have = ", ".join(f"{t} ({i.type})" for t, i in sorted(topics.items())) or "no topics"
        raise BagError(f"{where}: no namespace holds the mpr_ros topics {', '.join(ROLES)} "
                       f"(Float64MultiArray, Float64MultiArray, DiagnosticStatus); the bag has {have}")
    return full


@dataclass(frozen=True)
class BagSpec:
    """What a bag says it holds, from its first messages."""

    path: Path
    namespaces: tuple[str, ...]
    spec: dict | None
    """The first namespace's first env_spec message's spec dict; None for a bag without the topic."""
    env: str | None
    """The env name of the first episode event (None: no episode event)."""


def _spec_of(reader: BagReader, ns: str, topics: dict) -> dict | None:
    """The first env_spec message's dict, or None when the bag has no such topic."""
    name = f"{ns}/{SPEC_TOPIC}"
    if name not in topics:
        return None
    if full_type(topics[name].type) != SPEC_TYPE:
        raise BagError(f"{reader.path}: topic {name} has type {topics[name].type}, the mpr_ros contract "
                       f"expects {SPEC_TYPE}")
    for _, msg in reader.decoded([name]):
        try:
            return parse_env_spec(msg.data)
        except ContractError as e:
            raise BagError(f"{reader.path}: {name}: {e}") from None
    return None


def _first_env(reader: BagReader, ns: str) -> str | None:
    for _, msg in reader.decoded([f"{ns}/episode"]):
        return {kv.key: kv.value for kv in msg.values}.get("env")
    return None


def _unreadable(reader: BagReader) -> None:
    problems = [r.describe() for r in reader.recovery if r.problem]
    if problems and not any(r.messages for r in reader.recovery):
        raise BagError("; ".join(problems))


def _open(path) -> tuple[BagReader, dict]:
    reader = BagReader(path)
    topics = reader.topics  # from the summaries; a file without one is read whole here, filling recovery
    _unreadable(reader)
    return reader, topics


def read_spec(path, namespace: str | None = None) -> BagSpec:
    """The spec a bag carries and the env of its first episode event (a few messages read, not the whole
    bag); BagError for a bag that is not readable or holds no contract namespace."""
    reader, topics = _open(path)
    found = find_namespaces(topics, namespace, reader.path)
    ns = found[0]
    return BagSpec(Path(path), tuple(found), _spec_of(reader, ns, topics), _first_env(reader, ns))


def read_bag(path, env: str | None = None, obs_labels: Sequence[str] | None = None,
             namespace: str | None = None, joint_action_labels: Sequence[str] | None = None,
             action_sizes: tuple[int, int] | None = None) -> BagEpisodes:
    """Complete, labelled episodes of one bag, or a BagError naming the bag and the problem.

    joint_action_labels / action_sizes: continuous joint actions (the env description's joint_action_labels
    and the (ego, opponent) value counts); None: the discrete ("ego_action", "opponent_action") pair.
    """
    reader, topics = _open(path)
    out = BagEpisodes(Path(path))
    namespaces = find_namespaces(topics, namespace, reader.path)
    out.namespaces = tuple(namespaces)
    names = {f"{ns}/{role}": (ns, role) for ns in namespaces for role in ROLES}
    for name, (_, role) in names.items():
        if name not in topics:
            raise BagError(f"{reader.path}: no topic {name} ({ROLES[role]})")
        if full_type(topics[name].type) != ROLES[role]:
            raise BagError(f"{reader.path}: topic {name} has type {topics[name].type}, the mpr_ros contract "
                           f"expects {ROLES[role]}")
    # each schema is the installed type's; looked up now, while the table holds every topic of the bag
    classes = {name: reader.message_class(name) for name in names}
    spec_topics = [f"{ns}/{SPEC_TOPIC}" for ns in namespaces if f"{ns}/{SPEC_TOPIC}" in topics]
    for name in spec_topics:
        classes[name] = reader.message_class(name)
    first = namespaces[0]
    expected = tuple(obs_labels) if obs_labels is not None else None
    if expected is None:  # the labels the bag's first observation declares
        for _, msg in reader.decoded([f"{first}/observation"]):
            try:
                expected = step_labels(msg)
            except ContractError as e:
                raise BagError(f"{reader.path}: {first}/observation: {e}") from None
            break
        else:
            raise BagError(f"{reader.path}: {first}/observation holds no message")
    assembler = EpisodeAssembler(len(expected), action_sizes=action_sizes)
    joint_labels = JOINT_ACTION_LABELS if joint_action_labels is None else tuple(joint_action_labels)
    split = 1 if action_sizes is None else action_sizes[0]
    counters: Counter = Counter()
    first_error: dict[str, str] = {}

    def note(error: str | None, reason: str = "") -> None:
        if error:
            first_error.setdefault(reason or "assembly", error)

    from rclpy.serialization import deserialize_message

    # In publish-time order: a recorder writes messages as its executor takes them, which across topics need
    # not be the order they were published (a bag recorded live can hold an episode's start and end before the
    # last step messages of the episode before it). The sort is stable, so a bag whose publish times are all
    # equal or zero keeps its file order.
    out.spec = _spec_of(reader, first, topics)
    wanted = list(names) + (spec_topics if out.spec is not None else [])
    contract = sorted(reader.messages(wanted), key=lambda m: m.publish_time)
    # per-step messages, the bulk of a bag, are parsed straight from their CDR bytes (unpack_step_cdr: the
    # checks of unpack_step without rclpy's deserialization); episode events are rclpy messages
    spec_bytes = None
    for m in contract:
        if m.topic not in names:
            # a bag is of one spec: a second bridge of another env recorded into it is refused, not mixed
            if spec_bytes is not None and m.data != spec_bytes:
                other = parse_env_spec(deserialize_message(m.data, classes[m.topic]).data)
                raise BagError(f"{reader.path}: {', '.join(spec_topics)} holds two specs, "
                               f"{out.spec.get('name')!r} and {other.get('name')!r}; a bag trains one env "
                               f"(split it)")
            spec_bytes = m.data
            continue
        ns, role = names[m.topic]
        counters[f"{role}_messages"] += 1
        try:
            if role == "episode":
                try:
                    msg = deserialize_message(m.data, classes[m.topic])
                except Exception as e:  # rclpy raises a bare RuntimeError on bad CDR
                    raise ContractError("bad_cdr", f"log_time {m.log_time}: does not deserialize as "
                                                   f"{m.type}: {e}") from None
                values = {kv.key: kv.value for kv in msg.values}
                if msg.name == EPISODE_START and not values.get("opponent", "").strip():
                    counters["episodes_without_label"] += 1
                    continue
                ev = parse_episode_event(msg)
                if out.env is None:
                    out.env = ev["env"]
                if env is not None and ev["env"] != env:
                    counters["episodes_of_other_env"] += 1
                    first_error.setdefault("env", f"episode {ev['episode']} is of env {ev['env']!r}, "
                                                  f"expected {env!r}")
                    continue
                source = out.sources.setdefault(ns, ev["source"] or ns)
                if (ev["source"] or ns) != source:
                    # steps carry no source: two bridges in one namespace cannot be told apart
                    counters["rejected_shared_namespace"] += 1
                    first_error.setdefault("shared_namespace", f"{ns}: episode events of sources {source!r} "
                                                               f"and {ev['source']!r}")
                    continue
                if ev["kind"] == EPISODE_START:
                    note(assembler.start(ev["episode"], ev["opponent"], ev["episode_length"], source=ns))
                else:
                    note(assembler.end(ev["episode"], ev["steps"], ev["status"], ev["return"], source=ns))
            elif role == "observation":
                s = unpack_step_cdr(m.data, expected)
                note(assembler.observation(s.episode, s.step, s.values, source=ns))
            else:
                s = unpack_step_cdr(m.data, joint_labels)
                if action_sizes is None:
                    note(assembler.joint_action(s.episode, s.step, s.values[0], s.values[1], source=ns))
                else:
                    note(assembler.joint_action(s.episode, s.step, s.values[:split], s.values[split:],
                                                source=ns))
        except ContractError as e:
            counters[f"rejected_{e.reason}"] += 1
            first_error.setdefault(e.reason, f"{role}: {e}")
    _unreadable(reader)  # the full pass over the contract topics: how each file was read
    out.recovery = list(reader.recovery)
    out.warnings += [r.describe() for r in reader.recovery if r.problem]
    counters.update(assembler.counters)
    counters["episodes_incomplete"] += len(assembler.pending)
    out.episodes = [dataclasses.replace(e, source=out.sources.get(e.source, e.source))
                    for e in assembler.take()]
    out.obs_labels = tuple(expected)
    out.counters = dict(counters)
    if counters["episodes_without_label"]:
        out.warnings.append(f"{counters['episodes_without_label']} episodes have no opponent label and were "
                            f"dropped")
    if not out.episodes:
        reasons = "; ".join([f"{k}: {v}" for k, v in first_error.items()] + out.warnings)
        if counters["episodes_without_label"]:
            raise BagError(f"{reader.path}: {counters['episodes_without_label']} episodes have no opponent "
                           f"label (episode_start without an 'opponent' value); training needs the label of "
                           f"the opponent each episode was played against")
        raise BagError(f"{reader.path}: no complete episode on {', '.join(namespaces)}/{{observation, "
                       f"joint_action, episode}} "
                       f"({dict(counters)}){'; first problems: ' + reasons if reasons else ''}")
    return out


def load_episodes(paths: Iterable, env: str | None = None, obs_labels: Sequence[str] | None = None,
                  namespace: str | None = None, joint_action_labels: Sequence[str] | None = None,
                  action_sizes: tuple[int, int] | None = None) -> EpisodeSet:
    """Episodes of every bag under paths; a bag that fails is listed in ``failures`` and the others load.
    joint_action_labels and action_sizes: continuous joint actions (read_bag)."""
    found = EpisodeSet()
    for path in expand(paths):
        try:
            found.bags.append(read_bag(path, env, obs_labels, namespace, joint_action_labels, action_sizes))
        except (BagError, OSError) as e:
            found.failures.append((path, str(e)))
    return found
