"""The library's import graph: `midget/` never imports `app/` (but for `python -m midget`), no
module of `midget/` imports itself back through others, and every import points down the rooms
(layers) of `ROOMS` or stays in its own room. Imports inside functions count: they are how a
circle or a climb hides."""

import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1]

# The rooms (layers), lowest first, each a tuple of module-name prefixes: a module is in the room
# of the longest prefix that names it or a package above it, and may import from its own room
# and the rooms below, never from a room above. `midget` itself (its __init__: the version) is in
# the lowest room; every other module must be named by a prefix of its own (test below).
ROOMS = (
    # configs, errors, devices, the generation options and file checksums: read by everything, they read nothing
    ("base", ("midget", "midget.errors", "midget.config", "midget.device", "midget.options",
              "midget.checksum")),
    # the skeleton, motions and their beats, the audio frontend and the beat clock on it
    # (beatguide: its beat inputs are what training windows and sessions share; humanoid: the
    # skeleton's pose retargeted to the humanoid T-pose and onto an avatar's bind pose)
    ("body and sound", ("midget.skeleton", "midget.motion", "midget.beats", "midget.audio",
                        "midget.beatguide", "midget.humanoid")),
    # corpora, training windows, motion files (export reads and writes through data's readers;
    # the corpus importers write through it; avatar reads glTF avatars, gltf writes glTF dances)
    ("data", ("midget.data", "midget.export", "midget.avatar", "midget.gltf")),
    ("models", ("midget.models", "midget.losses")),
    # scores of dances, and where `midget eval` gets real ones (corpora, motion files)
    ("metrics", ("midget.metrics",)),
    # a model on disk and what a session puts around it: styles, smoothing, the foot lock
    ("session parts", ("midget.bundle", "midget.style", "midget.smoothing", "midget.footlock")),
    # generation, and what runs it: the selfcheck, the precision check, the step benchmark
    ("generation", ("midget.generate", "midget.selfcheck", "midget.precision", "midget.bench")),
    # what trains models and runs generation to study them
    ("training and studies", ("midget.train", "midget.distill", "midget.ablate", "midget.retime")),
    # the composition root; `python -m midget` (midget/__main__.py) is its command line's entry point
    ("app", ("app", "midget.__main__")),
)


def module_name(path: pathlib.Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports_of(path: pathlib.Path) -> set[str]:
    """Every module named by an import statement anywhere in the file (`from a.b import c`
    names a.b.c when that is a module, else a.b; a relative import is resolved)."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            module = node.module
            if node.level:
                base = package.split(".")[:len(package.split(".")) - (node.level - 1)]
                module = ".".join(base + ([node.module] if node.module else []))
            if module:
                out.add(module)
                out.update(f"{module}.{a.name}" for a in node.names)
    return out


def import_graph(folders=("midget",), parents: bool = False) -> dict[str, set[str]]:
    """Module -> the modules of `folders` it imports. With `parents`, an import of a.b.c also
    counts a.b and a (importing a module runs its packages' __init__ first)."""
    files = {module_name(p): p for folder in folders for p in (ROOT / folder).rglob("*.py")}
    graph = {}
    for name, path in files.items():
        deps = {d for d in imports_of(path) if d in files}
        if parents:
            deps |= {p for d in deps for p in (d.rsplit(".", k)[0] for k in range(1, d.count(".") + 1))
                     if p in files}
        # a module's own package (midget.models for midget.models.gpt) runs first anyway
        graph[name] = {d for d in deps if d != name and not name.startswith(d + ".")}
    return graph


def library_graph() -> dict[str, set[str]]:
    return import_graph(("midget",))


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while not comp or comp[-1] != v:
                comp.append(stack.pop())
                on.discard(comp[-1])
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def room_of(name: str, rooms) -> tuple[int, str] | None:
    """(index of the room, the prefix) of the longest prefix of `rooms` naming `name` or a
    package above it; None when none does."""
    found = [(len(p), i, p) for i, (_, prefixes) in enumerate(rooms) for p in prefixes
             if name == p or name.startswith(p + ".")]
    return max(found)[1:] if found else None


def climbs(graph: dict[str, set[str]], rooms) -> list[str]:
    """Every import from a lower room to a higher one, as "module imports target: room A is
    below room B", sorted."""
    out = []
    for name in sorted(graph):
        here = room_of(name, rooms)
        for dep in sorted(graph[name]):
            there = room_of(dep, rooms)
            if here and there and there[0] > here[0]:
                out.append(f"{name} imports {dep}: room {rooms[here[0]][0]!r} is below room {rooms[there[0]][0]!r}")
    return out


def test_the_cycle_finder_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_the_climb_finder_finds_a_climb():
    rooms = (("low", ("a", "b.leaf")), ("high", ("b",)))
    graph = {"a": {"b.x"}, "a.y": {"a"}, "b": {"a", "b.leaf"}, "b.leaf": {"a.y"}, "b.x": {"b.leaf"}}
    assert climbs(graph, rooms) == ["a imports b.x: room 'low' is below room 'high'"]
    assert climbs({"b.leaf": {"b"}}, rooms) == ["b.leaf imports b: room 'low' is below room 'high'"]
    assert climbs({"a": set(), "b": {"a"}}, rooms) == []
    assert room_of("b.leaf.z", rooms) == (0, "b.leaf") and room_of("c", rooms) is None


def test_the_library_has_no_import_cycle():
    graph = library_graph()
    assert "midget.models.stream_decoder" in graph and "midget.bundle" in graph
    assert cycles(graph) == []


def test_every_module_is_in_a_room_of_its_own_name():
    graph = import_graph(("midget", "app"))
    unplaced = sorted(n for n in graph if n != "midget" and (room_of(n, ROOMS) or (0, "midget"))[1] == "midget")
    assert unplaced == [], "add them to a room of ROOMS"
    assert room_of("midget.__main__", ROOMS)[0] == room_of("app.cli", ROOMS)[0] == len(ROOMS) - 1


def test_imports_point_down_the_rooms():
    graph = import_graph(("midget", "app"), parents=True)
    assert "midget.data.paired" in graph and "app.cli" in graph["midget.__main__"]
    assert climbs(graph, ROOMS) == []


def test_the_library_never_imports_the_app():
    # midget/__main__.py is `python -m midget`: the command line's entry point, not the library
    # (the one module of midget/ in the app's room); it is the one that imports app/
    importers = {p.relative_to(ROOT).as_posix() for p in (ROOT / "midget").rglob("*.py")
                 if any(d == "app" or d.startswith("app.") for d in imports_of(p))}
    assert importers == {"midget/__main__.py"}
