"""The layers of mpr_ros and msg_bridge, read from every import statement (functions included, by ast).

An import inside a function is an import all the same: it runs when the function does, and a test that
imports the modules never sees it. So the import graph here is every ``import`` and ``from ... import`` of
every file, and on it: no loop between modules, and each layer imports only the layers below it.

    core      mpr_ros's algorithms, envs and learners: never the studies, the nodes, the launcher, msg_bridge
              or ROS
    studies   the study runs: the core
    bridge    msg_bridge (the topic contract, bags): itself and the core, and nothing of it reaches torch,
              mpr_ros.fit or mpr_ros.learners (reading a bag must not load the learner)
    nodes     mpr_ros.nodes: the core and msg_bridge
    launcher  mpr_ros.nodes.launch: anything; nothing imports it (setup.py's mpr_graph entry point runs it)

Which layer a module is in comes from LAYERS, by its longest listed prefix; every package must be listed,
so a new one fails here until it is placed.
"""
import ast
from pathlib import Path
import re

REPO = Path(__file__).resolve().parents[1]
TOPS = ("mpr_ros", "msg_bridge")

LAYERS = {
    "mpr_ros": "core",  # the package and its top-level modules, unless listed below
    "mpr_ros.envs": "core",
    "mpr_ros.learners": "core",
    "mpr_ros.study": "studies",
    "mpr_ros.studies": "studies",
    "mpr_ros.nodes": "nodes",
    "mpr_ros.nodes.launch": "launcher",
    "msg_bridge": "bridge",
    "msg_bridge.bag": "bridge",
}
MAY_IMPORT = {
    "core": {"core"},
    "studies": {"core", "studies"},
    "bridge": {"core", "bridge"},
    "nodes": {"core", "bridge", "nodes"},
    "launcher": {"core", "bridge", "nodes"},
}
ROS = {"rclpy", "std_msgs", "sensor_msgs", "diagnostic_msgs", "rcl_interfaces", "builtin_interfaces",
       "rosgraph_msgs", "ament_index_python"}
"""ROS packages (and every rosidl* one, is_ros): what the core and the studies run without."""
BRIDGE_NEVER_REACHES = ("mpr_ros.fit", "mpr_ros.learners")
LAUNCHER = "mpr_ros.nodes.launch"
KNOWN_LOOPS: list[set[str]] = []
"""Loops known and not yet taken apart; each must still be there, so its entry goes when it does."""


def is_ros(top: str) -> bool:
    return top in ROS or top.startswith("rosidl")


def modules(repo: Path = REPO) -> dict[str, Path]:
    """{dotted name: file} of every module and package of mpr_ros and msg_bridge."""
    out = {}
    for top in TOPS:
        for path in sorted((repo / top).rglob("*.py")):
            parts = path.relative_to(repo).with_suffix("").parts
            out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def imports(path: Path, name: str, known) -> list[tuple[str, int]]:
    """[(imported module, line)] of every import statement in the file, at any depth; an internal import
    names the module it loads (``from mpr_ros import fit`` -> mpr_ros.fit, ``from mpr_ros.fit import
    Episode`` -> mpr_ros.fit), an external one its top-level package."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[:len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            subs = [f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in known]
            out += [(m, node.lineno) for m in subs] if subs else [(base, node.lineno)]
    resolved = []
    for target, line in out:
        if target.partition(".")[0] in TOPS:
            while target not in known and "." in target:  # a name inside a module: the module
                target = target.rpartition(".")[0]
        else:
            target = target.partition(".")[0]
        resolved.append((target, line))
    return resolved


def graph(repo: Path = REPO) -> tuple[dict[str, Path], dict[str, list[tuple[str, int]]]]:
    found = modules(repo)
    return found, {name: imports(path, name, found) for name, path in found.items()}


def layer(name: str) -> str:
    prefixes = [p for p in LAYERS if name == p or name.startswith(p + ".")]
    return LAYERS[max(prefixes, key=len)]


def internal_edges(edges) -> dict[str, set[str]]:
    """{module: the other modules of mpr_ros and msg_bridge it imports}."""
    return {m: {t for t, _ in targets if t.partition(".")[0] in TOPS and t != m}
            for m, targets in edges.items()}


def loops(edges: dict[str, set[str]]) -> list[set[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.add(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(component)

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def layer_violations(found, edges) -> list[str]:
    """Each import against the layers; empty when every one goes where it may."""
    bad = []
    for name, targets in sorted(edges.items()):
        own = layer(name)
        where = found[name].relative_to(REPO)
        for target, line in targets:
            top = target.partition(".")[0]
            if top in TOPS:
                if target != name and layer(target) not in MAY_IMPORT[own]:
                    bad.append(f"{where}:{line}: {own} module {name} imports {target} ({layer(target)})")
            elif is_ros(top) and own in ("core", "studies"):
                bad.append(f"{where}:{line}: {own} module {name} imports ROS ({target})")
            elif top == "torch" and own == "bridge":
                bad.append(f"{where}:{line}: msg_bridge module {name} imports torch")
    return bad


def reach(start: str, edges: dict[str, set[str]]) -> dict[str, str]:
    """{module: the module it was imported from} of everything that importing start loads (start: itself)."""
    parents, todo = {start: start}, [start]
    while todo:
        v = todo.pop()
        for w in sorted(edges.get(v, ())):
            if w not in parents:
                parents[w] = v
                todo.append(w)
    return parents


def test_every_package_has_a_layer():
    found = modules()
    packages = sorted(n for n, p in found.items() if p.name == "__init__.py")
    unlisted = [p for p in packages if p not in LAYERS]
    assert not unlisted, f"packages without a layer: {unlisted}; place each in test_layers.LAYERS"
    stale = [p for p in LAYERS if p not in found]
    assert not stale, f"LAYERS lists modules that do not exist: {stale}"


def test_imports_go_down_the_layers():
    found, edges = graph()
    assert not layer_violations(found, edges), "\n".join(layer_violations(found, edges))


def test_no_import_loop():
    _, edges = graph()
    found = loops(internal_edges(edges))
    new = [sorted(c) for c in found if c not in KNOWN_LOOPS]
    assert not new, f"import loops: {new}"
    gone = [sorted(c) for c in KNOWN_LOOPS if c not in found]
    assert not gone, f"KNOWN_LOOPS lists loops that are gone: {gone}; remove them"


def test_msg_bridge_never_reaches_the_learner():
    found, edges = graph()
    inner = internal_edges(edges)
    bad = []
    for name in sorted(n for n in found if layer(n) == "bridge"):
        parents = reach(name, inner)
        for module in parents:
            chain = [module]
            while chain[-1] != name:
                chain.append(parents[chain[-1]])
            via = " <- ".join(chain)
            if module.startswith(BRIDGE_NEVER_REACHES):
                bad.append(f"{name} loads {via}")
            if any(t == "torch" for t, _ in edges[module]):
                bad.append(f"{name} loads torch through {via}")
    assert not bad, "\n".join(bad)


def test_only_the_entry_point_imports_the_launcher():
    _, edges = graph()
    importers = sorted(n for n, targets in edges.items()
                       if n != LAUNCHER and any(t == LAUNCHER for t, _ in targets))
    assert not importers, f"{importers} import the launcher, which imports the nodes"
    entry = re.search(r"'mpr_graph = ([\w.]+):main'", (REPO / "setup.py").read_text())
    assert entry and entry.group(1) == LAUNCHER
