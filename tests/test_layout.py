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
