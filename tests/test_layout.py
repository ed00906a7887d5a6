"""The repository's shape: every package folder is importable as uarr.*, and CI runs the README's test command."""

from __future__ import annotations

import importlib
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_every_package_folder_imports_under_uarr() -> None:
    for top in ("shared", "services", "viewer", "deploy"):
        for init in (ROOT / top).rglob("__init__.py"):
            rel = init.parent.relative_to(ROOT)
            importlib.import_module("uarr." + ".".join(rel.parts))


def test_ci_runs_the_readme_test_command() -> None:
    readme = (ROOT / "README.md").read_text()
    block = re.search(r"## The two commands.*?```bash\n(.*?)```", readme, re.S)
    assert block is not None, "README must give the two commands in a bash block"
    commands = [ln for ln in block.group(1).splitlines() if ln and not ln.startswith("#")]
    assert len(commands) == 2, commands
    main_cmd, test_cmd = commands
    assert "pip install" in main_cmd and "uarr " in main_cmd
    assert test_cmd in (ROOT / ".ci" / "run").read_text(), ".ci/run must run the README's test command verbatim"


def test_readme_topic_table_is_generated_from_the_topics() -> None:
    from uarr.shared.topics import readme_table

    readme = (ROOT / "README.md").read_text()
    block = re.search(r"<!-- topics:begin[^>]*-->\n(.*?)\n<!-- topics:end -->", readme, re.S)
    assert block is not None, "README must carry the topic table between the topics markers"
    assert block.group(1).strip() == readme_table().strip(), (
        "regenerate: python -c 'from uarr.shared.topics import readme_table; print(readme_table())'"
    )


# Vehicle services and the pure math never reach a study tool or the simulator (transitively, within uarr).
VEHICLE = ("uarr.services.control", "uarr.services.sensing", "uarr.services.estimator", "uarr.services.canbridge")
TOOLS = ("uarr.services.sim", "uarr.services.experiment", "uarr.services.identify", "uarr.bench")


def _module_file(name: str) -> Path | None:
    rel = Path(*name.split(".")[1:])
    for cand in (ROOT / rel.with_suffix(".py"), ROOT / rel / "__init__.py"):
        if cand.exists():
            return cand
    return None


def _imports(file: Path) -> set[str]:
    import ast

    out: set[str] = set()
    for node in ast.walk(ast.parse(file.read_text())):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.startswith("uarr."))
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("uarr."):
            out.add(node.module)
            out.update(f"{node.module}.{a.name}" for a in node.names if _module_file(f"{node.module}.{a.name}"))
    return out


def test_vehicle_services_import_no_study_tool_and_no_simulator() -> None:
    bad: list[str] = []
    for pkg in VEHICLE:
        folder = ROOT / Path(*pkg.split(".")[1:])
        for file in folder.glob("*.py"):
            if file.name.startswith("test_"):
                continue
            start = f"{pkg}.{file.stem}" if file.stem != "__init__" else pkg
            seen, todo = {start}, [start]
            while todo:
                name = todo.pop()
                f = _module_file(name)
                if f is None:
                    continue
                for dep in _imports(f):
                    if dep.startswith(TOOLS):
                        bad.append(f"{start} -> ... {name} -> {dep}")
                    elif dep not in seen:
                        seen.add(dep)
                        todo.append(dep)
    assert not bad, "vehicle code imports a study tool or the simulator:\n" + "\n".join(sorted(set(bad)))
