"""Every command line in the README is tested (issue 19, part 2): a changed CLI flag breaks this test, not the user.

What counts as a command: every simple command in the README's fenced ``bash`` blocks (comments stripped,
continuation lines joined, ``;`` / ``&&`` / ``||`` chains split, ``R=...`` assignments expanded as ``$R``,
redirections set aside), and every inline code span of the prose that starts with one of :data:`PREFIXES` or is a
benchmark with flags (``bench/site.py --out ...``). Inline, ``[...]`` marks an optional part and ``a|b``
alternatives: every variant is checked. In a fenced block they are what bash makes of them (literal words).

Every command is **parse-checked** by its program's own parser (:func:`test_readme_command_parses`):
- ``uarr ...``: :func:`uarr.deploy.cli.build_parser`; a command that hands the rest to another parser (``uarr
  view``, ``uarr service``) is followed into it (:func:`stop_at_parse`), ``uarr service`` also through its typed
  config (``--set``), ``uarr up`` through the launcher's plan and every process it would start up to its start
  (services: options and typed config; viewers: options). Inline spans may quote a command in part: what they give
  must parse, a required argument they leave out may be missing (``uarr experiment latency``);
- ``python bench/X.py ...`` and ``python -m MODULE ...`` (python-can's tools, venv): the script runs up to its own
  ``parse_args`` and stops there; python-can's tools must hand nothing to the log writer;
- ``python -m pytest ...``: pytest's own parser (in a child), then the marker selection in effect must select at
  least one test of the files given (read from their source);
- ``rerun ...``: the subcommand exists and its help names every flag given; ``pip install -e``: the target is this
  project and its extras exist.

Then every fenced command is **run** here (:data:`RUN_HERE`: against a short scenario where it starts something
long, on a free loopback endpoint, viewers off), run by another test (:data:`RUN_ELSEWHERE` names it), or on
:data:`NOT_RUN` with the reason. A fenced command on none of them fails
:func:`test_every_fenced_command_is_run_or_listed`; an entry no longer in the README fails
:func:`test_the_lists_name_only_commands_the_readme_has`. README commands that fail as written are on
:data:`KNOWN_FAILURES` (strict xfail: fixing the README makes the entry stale, and the test says so). The stack
runs are marked ``closed_loop``.
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import io
import re
import runpy
import subprocess
import sys
import time
import tomllib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
PREFIXES = ("uarr ", ".venv/bin/", "python ", "python3 ", "pytest ", "rerun ")  # inline code spans that are commands
BENCH_SPAN = re.compile(r"^bench/\w+\.py -")  # `bench/site.py --out ...`: a benchmark with its flags, run by python


# --------------------------------------------------------------------------------------------------------------
# The README's commands
# --------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Command:
    text: str  # as written (one line, comment stripped): the key of the lists below
    argv: tuple[str, ...]  # the words the shell (or, inline, the reader) passes
    line: int  # README line of the command
    inline: bool  # an inline code span in the prose (else: a fenced bash block)
    redirects: tuple[str, ...] = ()  # "> FILE" and the like, not part of argv

    def __str__(self) -> str:
        return f"README.md:{self.line}: {self.text}"


OPERATORS = ("&&", "||", ";", "|", "&")
REDIRECTS = (">>", ">", "<", "2>")


def shell_words(line: str, env: dict[str, str]) -> list[tuple[str, bool]]:
    """Split one (joined) line as bash would, enough for a README: quotes, backslash escapes, ``$VAR`` and
    ``${VAR}`` (from ``env``; an undefined one is an error), comments (``#`` at the start of a word), control
    operators and redirections. Returns (word, is_operator) pairs."""
    out: list[tuple[str, bool]] = []
    word: list[str] = []
    in_word = False
    i, n = 0, len(line)

    def flush() -> None:
        nonlocal in_word
        if in_word:
            out.append(("".join(word), False))
        word.clear()
        in_word = False

    def expand(j: int) -> int:
        m = re.match(r"\$(?:\{(\w+)\}|(\w+))", line[j:])
        if m is None:
            word.append("$")
            return j + 1
        name = m.group(1) or m.group(2)
        if name not in env:
            raise ValueError(f"undefined shell variable ${name} in: {line}")
        word.append(env[name])
        return j + m.end()

    while i < n:
        c = line[i]
        if c == "\\" and i + 1 < n:
            word.append(line[i + 1])
            in_word = True
            i += 2
        elif c == "'":
            j = line.index("'", i + 1)
            word.append(line[i + 1 : j])
            in_word = True
            i = j + 1
        elif c == '"':
            in_word = True
            i += 1
            while line[i] != '"':
                if line[i] == "\\" and line[i + 1] in '"\\$`':
                    word.append(line[i + 1])
                    i += 2
                elif line[i] == "$":
                    i = expand(i)
                else:
                    word.append(line[i])
                    i += 1
            i += 1
        elif c == "$":
            in_word = True
            i = expand(i)
        elif c.isspace():
            flush()
            i += 1
        elif c == "#" and not in_word:
            break  # a comment to the end of the line
        else:
            op = next(
                (o for o in (*REDIRECTS, *OPERATORS) if line.startswith(o, i) and (o != "2>" or not in_word)), None
            )
            if op is not None:
                flush()
                out.append((op, True))
                i += len(op)
            else:
                word.append(c)
                in_word = True
                i += 1
    flush()
    return out


def _strip_comment(line: str) -> str:
    """The line up to its shell comment (a ``#`` that starts a word outside quotes), right-stripped."""
    quote = ""
    for i, c in enumerate(line):
        if quote:
            if c == quote:
                quote = ""
        elif c in "'\"":
            quote = c
        elif c == "#" and (i == 0 or line[i - 1].isspace()):
            return line[:i].rstrip()
    return line.rstrip()


def fenced_commands(text: str) -> list[Command]:
    """The simple commands of every fenced ``bash`` block, in order; assignments ``NAME=value`` alone on a
    command set a variable for the rest of the block (and are not commands)."""
    cmds: list[Command] = []
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        if not re.match(r"^```(bash|sh|shell|console)\s*$", lines[i]):
            if lines[i].startswith("```"):  # another language's block: skip it whole
                i += 1
                while i < len(lines) and not lines[i].startswith("```"):
                    i += 1
            i += 1
            continue
        env: dict[str, str] = {}
        i += 1
        while i < len(lines) and not lines[i].startswith("```"):
            start, logical = i + 1, lines[i]
            while logical.endswith("\\") and i + 1 < len(lines):  # continuation lines
                i += 1
                logical = logical[:-1] + " " + lines[i].strip()
            i += 1
            code = _strip_comment(logical)
            if not code.strip():
                continue
            words = shell_words(code, env)
            pieces = re.split(r"\s*(?:&&|\|\||;|\|)\s*", code)  # the text of each simple command (no quoted ops)
            group: list[tuple[str, bool]] = []
            k = 0
            for w in [*words, (";", True)]:
                if w[1] and w[0] in OPERATORS:
                    if group:
                        argv, redirects = _split_redirects(group)
                        piece = " ".join(pieces[k].split()) if k < len(pieces) else " ".join(argv)
                        assign = [a for a in argv if re.match(r"^\w+=", a)]
                        if argv and len(assign) == len(argv):
                            for a in assign:
                                name, _, value = a.partition("=")
                                env[name] = value
                        else:
                            cmds.append(Command(piece, tuple(argv), start, False, tuple(redirects)))
                    group = []
                    k += 1
                else:
                    group.append(w)
        i += 1
    return cmds


def _split_redirects(words: list[tuple[str, bool]]) -> tuple[list[str], list[str]]:
    argv: list[str] = []
    redirects: list[str] = []
    it = iter(words)
    for w, is_op in it:
        if is_op:
            target = next(it, ("", False))[0]
            redirects.append(f"{w} {target}")
        else:
            argv.append(w)
    return argv, redirects


def _blank_fences(text: str) -> str:
    """``text`` with every fenced block's lines emptied (line numbers kept)."""
    out, fence = [], False
    for ln in text.splitlines():
        if ln.startswith("```"):
            fence = not fence
            out.append("")
        else:
            out.append("" if fence else ln)
    return "\n".join(out)


def inline_spans(text: str) -> list[tuple[int, str]]:
    """Every inline code span of the prose that starts with one of :data:`PREFIXES`: (line, text with its
    line breaks as spaces). A span may run over lines within a paragraph, as in Markdown."""
    prose = _blank_fences(text)
    spans = []
    for m in re.finditer(r"(?<!`)(`+)(?!`)(.+?)(?<!`)\1(?!`)", prose, re.S):
        body = m.group(2)
        if "\n\n" in body:
            continue
        body = " ".join(body.split())
        if body.startswith(PREFIXES) or BENCH_SPAN.match(body):
            spans.append((prose.count("\n", 0, m.start()) + 1, body))
    return spans


def variants(span: str) -> list[str]:
    """The command lines an inline span stands for: without its ``[...]`` parts, with each one alone and with
    all of them; and, for a word ``a|b``, one line per alternative."""
    groups = list(re.finditer(r"\[([^\[\]]*)\]", span))
    lines = []
    for keep in [set(), *({k} for k in range(len(groups))), set(range(len(groups)))]:
        text, last = "", 0
        for k, g in enumerate(groups):
            text += span[last : g.start()] + (g.group(1) if k in keep else "")
            last = g.end()
        lines.append(" ".join((text + span[last:]).split()))
    out: list[str] = []
    for line in dict.fromkeys(lines):
        alts = [w.split("|") if re.fullmatch(r"[\w.,/-]+(\|[\w.,/-]+)+", w) else [w] for w in line.split(" ")]
        width = max(len(a) for a in alts)
        for k in range(width):
            out.append(" ".join(a[min(k, len(a) - 1)] for a in alts))
    return list(dict.fromkeys(out))


def inline_commands(text: str) -> list[Command]:
    cmds = []
    for line, span in inline_spans(text):
        for v in variants(span):
            try:
                words = shell_words(v.replace("…", "REASON"), {})
            except ValueError:  # a $VARIABLE in prose: its words as written (the parse check then judges them)
                words = [(w, False) for w in v.split()]
            pieces: list[list[tuple[str, bool]]] = [[]]
            for w in words:
                if w[1] and w[0] in OPERATORS:
                    pieces.append([])
                else:
                    pieces[-1].append(w)
            for p in pieces:
                argv, redirects = _split_redirects(p)
                if argv and BENCH_SPAN.match(span):
                    argv = ["python", *argv]
                if argv:
                    cmds.append(Command(span, tuple(argv), line, True, tuple(redirects)))
    return cmds


TEXT = README.read_text()
FENCED = fenced_commands(TEXT)
INLINE = inline_commands(TEXT)
COMMANDS = [*FENCED, *INLINE]


# --------------------------------------------------------------------------------------------------------------
# Parse checks: each program's own parser
# --------------------------------------------------------------------------------------------------------------

PLACEHOLDER = re.compile(r"(?<![\w-])[A-Z]{2,}[A-Z0-9_]*(?![\w-])|\.\.\.$|REASON")  # DIR, FILE..., tcp/ROUTER:7447
VALUES = {"N": "1"}  # placeholders that must parse as a number


def has_placeholder(argv: tuple[str, ...] | list[str]) -> bool:
    return any(PLACEHOLDER.search(a) or a in VALUES for a in argv)


class Parsed(BaseException):  # not an Exception: a script's own ``except Exception`` must not swallow it
    def __init__(self, parser: argparse.ArgumentParser, result: Any) -> None:
        super().__init__(parser.prog)
        self.parser, self.result = parser, result


@contextlib.contextmanager
def stop_at_parse() -> Iterator[None]:
    """While active, the outermost ``ArgumentParser.parse_args`` / ``parse_known_args`` parses for real (an
    error exits as argparse does) and then raises :class:`Parsed` instead of returning: a program runs up to
    its own parser and no further."""
    depth = [0]
    saved = {name: getattr(argparse.ArgumentParser, name) for name in ("parse_args", "parse_known_args")}

    def wrap(f: Callable[..., Any]) -> Callable[..., Any]:
        def call(self: argparse.ArgumentParser, *a: Any, **k: Any) -> Any:
            depth[0] += 1
            try:
                result = f(self, *a, **k)
            finally:
                depth[0] -= 1
            if depth[0] == 0:
                raise Parsed(self, result)
            return result

        return call

    for name, f in saved.items():
        setattr(argparse.ArgumentParser, name, wrap(f))
    try:
        yield
    finally:
        for name, f in saved.items():
            setattr(argparse.ArgumentParser, name, f)


def run_to_parser(what: str, fn: Callable[[], Any]) -> Parsed:
    """Run ``fn`` until its argument parser has parsed; argparse's message (an assertion) if it refused."""
    err = io.StringIO()
    try:
        with stop_at_parse(), contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            fn()
    except Parsed as p:
        return p
    except SystemExit as e:
        raise AssertionError(f"{what}: refused by its parser (exit {e.code}): {err.getvalue().strip()}") from None
    raise AssertionError(f"{what}: returned without parsing any arguments")


def parse_strict(parser: argparse.ArgumentParser, argv: list[str], what: str) -> argparse.Namespace:
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            return parser.parse_args(argv)
    except SystemExit as e:
        raise AssertionError(f"{what}: refused by its parser (exit {e.code}): {err.getvalue().strip()}") from None


def _subparsers(p: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for a in p._actions:
        if isinstance(a, argparse._SubParsersAction):
            return dict(a.choices)
    return {}


def _resolve(p: argparse.ArgumentParser, argv: list[str]) -> argparse.ArgumentParser:
    """The (sub)parser that ``argv``'s leading subcommand words select."""
    for w in argv:
        subs = _subparsers(p)
        if w not in subs:
            break
        p = subs[w]
    return p


def _relax(p: argparse.ArgumentParser) -> None:
    """No argument required anywhere (a reference to a command names it without its arguments)."""
    for a in p._actions:
        a.required = False
        if isinstance(a, argparse._SubParsersAction):
            for sub in a.choices.values():
                _relax(sub)


def check_uarr(cmd: Command, argv: list[str], mp: pytest.MonkeyPatch) -> list[str]:
    from uarr.deploy import cli

    what = f"uarr {' '.join(argv)}"
    try:
        ns = parse_strict(cli.build_parser(), argv, what)
    except AssertionError as strict:
        if not cmd.inline:
            raise
        # prose quotes a command in part (`uarr experiment latency`, `uarr up --site-map`): what it gives must
        # parse (words, flags, values), what it leaves out may be required
        parser = cli.build_parser()
        _relax(parser)
        sub = _resolve(parser, argv)
        if argv and argv[-1].startswith("-"):  # `uarr up --site-map`: the flag exists and takes a value
            act = sub._option_string_actions.get(argv[-1])
            assert act is not None, f"{what}: {sub.prog} has no option {argv[-1]}"
            if act.nargs != 0:
                argv = argv[:-1]
        parse_strict(parser, argv, what)
        lacks = str(strict).rsplit("error: ", 1)[-1]
        return [f"in part (prose): what it gives parses in uarr's parser; as written: {lacks}"]
    done = ["uarr's parser"]
    sub = _resolve(cli.build_parser(), argv)
    if any(a.nargs == argparse.REMAINDER for a in sub._actions):  # uarr view / uarr service: the next parser
        got = run_to_parser(what, lambda: ns.func(ns))
        done.append(f"then {got.parser.prog!r}'s parser")
    if argv[0] == "service":
        done.append(check_service_config(what, ns, mp))
    if argv[0] == "up" and not has_placeholder(argv):
        done.append(check_up_plan(what, argv, mp))
    return done


def check_service_config(what: str, ns: argparse.Namespace, mp: pytest.MonkeyPatch) -> str:
    """``uarr service NAME ...`` up to the service's start: its options and its typed config (``--set``)."""
    import importlib

    from uarr.deploy import cli

    mod = importlib.import_module(cli.SERVICES[ns.name])
    started: list[Any] = []
    mp.setattr(mod, "serve", lambda *a, **k: started.append(a) or 0)
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        rc = cli.main(["service", ns.name, *ns.rest])
    assert rc == 0 and started, f"{what}: exit {rc} before the service started: {err.getvalue().strip()}"
    return f"{ns.name}'s config with the given --set"


def check_up_plan(what: str, argv: list[str], mp: pytest.MonkeyPatch) -> str:
    """``uarr up ...`` through the launcher's plan (profile, combinations, site file), the scenario loaded, and
    every process it would start run up to its own start (services: parse and typed config; viewers: parse)."""
    import importlib

    from uarr.deploy import cli, launcher
    from uarr.shared.scenarios import load_scenario

    opts: list[Any] = []
    mp.setattr(launcher, "run_up", lambda opt: opts.append(opt) or 0)
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        rc = cli.main(argv)
    assert rc == 0 and opts, f"{what}: refused before starting anything (exit {rc}): {err.getvalue().strip()}"
    opt = opts[0]
    if opt.scenario and not opt.site:
        load_scenario(opt.scenario)
    started = []
    for child in launcher.plan(opt):
        if "-m" not in child.argv:
            continue
        k = child.argv.index("-m")
        mod = importlib.import_module(child.argv[k + 1])
        rest = child.argv[k + 2 :]
        label = f"{what}: {child.name} ({child.argv[k + 1]} {' '.join(rest)})"
        if hasattr(mod, "serve"):
            calls: list[Any] = []
            mp.setattr(mod, "serve", lambda *a, _c=calls, **k: _c.append(a) or 0)
            with contextlib.redirect_stderr(err):
                rc = mod.main(rest)
            assert rc == 0 and calls, f"{label}: exit {rc} before it started"
        else:
            run_to_parser(label, lambda m=mod, r=rest: m.main(r))
        started.append(child.name)
    return f"the launcher's plan: {', '.join(started)} configured"


def check_python(cmd: Command, argv: list[str], mp: pytest.MonkeyPatch) -> list[str]:
    if argv[:1] == ["-m"]:
        module, rest = argv[1], argv[2:]
        if module == "pytest":
            return check_pytest(rest)
        mp.setattr(sys, "argv", [module, *rest])
        got = run_to_parser(
            f"python -m {module}", lambda: runpy.run_module(module, run_name="__main__", alter_sys=True)
        )
        done = [f"{module}'s parser"]
        post = MODULE_CHECKS.get(module)
        if post is not None:
            done.append(post(got, rest))
        return done
    script = ROOT / argv[0]
    assert script.is_file(), f"{cmd}: no such script {argv[0]}"
    rest = argv[1:]
    if "ArgumentParser(" not in script.read_text():
        assert not rest, f"{cmd}: {argv[0]} takes no arguments, given {rest}"
        return [f"{argv[0]} takes no arguments and none are given (not started: it may write files)"]
    mp.setattr(sys, "argv", [str(script), *rest])
    got = run_to_parser(f"python {' '.join(argv)}", lambda: runpy.run_path(str(script), run_name="__main__"))
    if isinstance(got.result, tuple):  # parse_known_args: nothing may be left over
        assert not got.result[1], f"{cmd}: not understood by {argv[0]}: {got.result[1]}"
    return [f"{argv[0]}'s own parser"]


def _can_tool(got: Parsed, rest: list[str]) -> str:
    """python-can's tools hand unknown options to the log writer (``--endpoint=...`` reaches no bus): none may be
    left over, and the interface must be registered (``uarr_zenoh``: the ``can.interface`` entry point)."""
    import can

    ns, unknown = got.result if isinstance(got.result, tuple) else (got.result, [])
    extra = [*getattr(ns, "extra_args", []), *unknown]
    assert not extra, f"python-can would hand these to the log writer, not the bus: {extra}"
    assert ns.interface in can.interfaces.VALID_INTERFACES, f"no python-can interface {ns.interface!r}"
    return f"nothing left for the writer; interface {ns.interface} registered; bus kwargs {ns.bus_kwargs}"


MODULE_CHECKS: dict[str, Callable[[Parsed, list[str]], str]] = {
    "can.logger": _can_tool,
    "can.viewer": _can_tool,
    "can.player": _can_tool,
}


PREPARE = """
import json, sys
from _pytest.config import _prepareconfig
c = _prepareconfig(sys.argv[1:])
print(json.dumps({"args": list(c.args), "markexpr": c.option.markexpr, "keyword": c.option.keyword}))
"""


def check_pytest(rest: list[str]) -> list[str]:
    """pytest's own parser (options, ini) in a child; then, from the test files' source, the marker selection in
    effect must select at least one test of the files given (a marked file under the default ``-m`` runs none)."""
    r = subprocess.run([sys.executable, "-c", PREPARE, *rest], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 0, f"pytest {' '.join(rest)}: refused: {r.stderr.strip()[-1500:]}"
    cfg = __import__("json").loads(r.stdout.strip().splitlines()[-1])
    files: list[Path] = []
    for a in cfg["args"]:
        p = ROOT / a.split("::")[0]
        assert p.exists(), f"pytest {' '.join(rest)}: no such path {a}"
        files += [p] if p.is_file() else sorted(p.rglob("test_*.py"))
    selected = [t for f in files for t, marks in marked_tests(f) if selects(cfg["markexpr"], marks)]
    assert selected, f"pytest {' '.join(rest)}: -m {cfg['markexpr']!r} selects none of the tests in {cfg['args']}"
    return [f"pytest's parser; -m {cfg['markexpr']!r} selects {len(selected)} test(s) in {len(files)} file(s)"]


def _marks_of(node: ast.expr) -> set[str]:
    out = set()
    for n in ast.walk(node):
        if isinstance(n, ast.Attribute) and isinstance(n.value, ast.Attribute) and n.value.attr == "mark":
            out.add(n.attr)
    return out


def marked_tests(path: Path) -> list[tuple[str, set[str]]]:
    """The test functions of a file with their markers, from the source (module ``pytestmark`` included)."""
    tree = ast.parse(path.read_text())
    module: set[str] = set()
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "pytestmark" for t in node.targets):
            module |= _marks_of(node.value)
    out = []
    for node in tree.body:
        funcs = [node]
        if isinstance(node, ast.ClassDef) and node.name.startswith("Test"):
            funcs = [n for n in node.body if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef)]
            module_c = module | {m for d in node.decorator_list for m in _marks_of(d)}
        else:
            module_c = module
        for f in funcs:
            if isinstance(f, ast.FunctionDef | ast.AsyncFunctionDef) and f.name.startswith("test"):
                out.append((f"{path.name}::{f.name}", module_c | {m for d in f.decorator_list for m in _marks_of(d)}))
    return out


def selects(markexpr: str, marks: set[str]) -> bool:
    if not markexpr:
        return True
    from _pytest.mark.expression import Expression

    return bool(Expression.compile(markexpr).evaluate(lambda name, **_: name in marks))


def _rerun_help(sub: list[str]) -> str:
    exe = Path(sys.executable).with_name("rerun")
    r = subprocess.run([str(exe), *sub, "--help"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, f"rerun {' '.join(sub)} --help: exit {r.returncode}: {r.stderr.strip()[-500:]}"
    return r.stdout


def check_rerun(cmd: Command, argv: list[str], mp: pytest.MonkeyPatch) -> list[str]:
    """The rerun CLI (clap, not Python): the subcommand path exists and its help names every ``--flag`` given."""
    sub: list[str] = []
    text = _rerun_help(sub)
    rest = list(argv)
    while rest and not rest[0].startswith("-"):
        section = text.split("Commands:", 1)[1].split("\n\n", 1)[0] if "Commands:" in text else ""
        if not re.search(rf"^\s+{re.escape(rest[0])}\s", section, re.M):
            break  # a file or URL, not a subcommand
        sub.append(rest.pop(0))
        text = _rerun_help(sub)
    flags = [a.split("=", 1)[0] for a in rest if a.startswith("--")]
    missing = [f for f in flags if not re.search(rf"(?<![\w-]){re.escape(f)}(?![\w-])", text)]
    assert not missing, f"{cmd}: rerun {' '.join(sub)} has no {missing}"
    return [f"rerun {' '.join(sub) or '(viewer)'}: subcommand and flags {flags} in its help"]


def check_pip(cmd: Command, argv: list[str], mp: pytest.MonkeyPatch) -> list[str]:
    """``pip install -e TARGET``: the target is this project and its extras exist."""
    assert argv[:2] == ["install", "-e"] and len(argv) == 3, f"{cmd}: not the README's install line"
    m = re.fullmatch(r"\.(?:\[([\w,]+)\])?", argv[2])
    assert m, f"{cmd}: {argv[2]} is not this project"
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    extras = [e for e in (m.group(1) or "").split(",") if e]
    unknown = [e for e in extras if e not in project.get("optional-dependencies", {})]
    assert not unknown, f"{cmd}: pyproject.toml has no extra {unknown}"
    return [f"pip install -e of {project['name']}, extras {extras or 'none'} declared"]


PROGRAMS: dict[str, Callable[[Command, list[str], pytest.MonkeyPatch], list[str]]] = {
    "uarr": lambda cmd, argv, mp: check_uarr(cmd, argv, mp),
    "python": check_python,
    "python3": check_python,
    "rerun": check_rerun,
    "pip": check_pip,
}


def program(argv: tuple[str, ...]) -> tuple[str, list[str]]:
    name = argv[0].removeprefix(".venv/bin/")
    return name, [VALUES.get(a, a) for a in argv[1:]]


def parse_check(cmd: Command, mp: pytest.MonkeyPatch) -> list[str]:
    name, argv = program(cmd.argv)
    if name == "pytest":
        return check_pytest(argv)
    assert name in PROGRAMS, f"{cmd}: no parse check for program {name!r}: add one to PROGRAMS"
    return PROGRAMS[name](cmd, argv, mp)


# --------------------------------------------------------------------------------------------------------------
# What happens to each fenced command beyond its parse check. Keys: the command as the README writes it (one
# line, its comment stripped). The fenced commands run here are the keys of RUN_HERE.
# --------------------------------------------------------------------------------------------------------------

GOLDEN = "tests/golden/golden_step_hcc_mu.mcap"

RUN_HERE = {  # command -> the test of this file that runs it
    "uarr scenarios": "test_cheap_commands_run",
    "uarr sim --scenario step_dry --out traj.npz": "test_cheap_commands_run",  # step_dry cut to 3 m
    "uarr plan --width 6.09 --length 25 --passes 4 --out site.csv": "test_cheap_commands_run",
    'uarr replay FILE --fast --start-s 20 --keys "state,mu,control/**"': "test_cheap_commands_run",  # the golden file
    # the recording block on mu_step cut to 12 m: its replay, process replay and report on the file it records
    "uarr up --scenario mu_step --controller hcc_mu --lockstep --record out/session": "test_recording_block_records",
    "uarr up --scenario mu_step --controller hcc_mu --lockstep": "test_recording_block_records",  # the same + --record
    "uarr replay out/session/session-0000.mcap --speed 10": "test_recording_block_replays",
    "uarr process-replay FILE": "test_recording_block_process_replays",
    "uarr report FILE... --out out/rep": "test_recording_block_reports",
    "uarr export-mcap out/session/session-0000.mcap --out out/session/foxglove.mcap": (
        "test_recording_block_exports_for_foxglove"
    ),
    # the mission lines, in order, against `uarr up` (real time, no scenario), lanes.csv from `uarr plan`
    "uarr mission load_path --path lanes.csv": "test_mission_lines_run_against_a_live_stack",
    "uarr mission arm": "test_mission_lines_run_against_a_live_stack",
    "uarr mission start": "test_mission_lines_run_against_a_live_stack",
    "uarr mission pause": "test_mission_lines_run_against_a_live_stack",
    'uarr mission stop --reason "person on site"': "test_mission_lines_run_against_a_live_stack",
    'uarr mission clear_stop --reason "site cleared by J. Doe"': "test_mission_lines_run_against_a_live_stack",
    "uarr up --scenario step_dry --wait-for office": "test_wait_for_holds_the_roller_until_the_client_is_there",
}

LAUNCHER = "deploy/test_launcher.py"
IDENTIFY = "services/identify/test_cli.py"
BROWSER = "viewer/web/test_browser.py"
RUN_ELSEWHERE: dict[str, tuple[str, str]] = {  # command -> (file, test) that runs it, or the function it calls
    ".venv/bin/uarr up --scenario step_dry --lockstep": (
        "tests/test_stack.py",
        "test_lockstep_stack_equals_the_in_process_runner",  # step_dry cut to 12 m, `--scenario FILE --lockstep`
    ),
    # the paper's matrix through run_matrix, what `uarr experiment paper` calls (3 seeds, both actuators)
    "uarr experiment paper --out out/paper": ("tests/test_closed_loop.py", "test_every_run_completes_without_folding"),
    "uarr experiment paper --out out/s2 --actuator S2 --seeds 5": (
        "tests/test_closed_loop.py",
        "test_every_run_completes_without_folding",
    ),
    "uarr experiment run --scenarios shuttle_dry,shared/scenarios/site_wet.toml --controllers hcc_mu,lqr --seeds 3 --out out/c": (  # noqa: E501
        "services/experiment/test_report.py",
        "test_experiment_run_cli_on_a_scenario_file",  # `uarr experiment run` on a scenario file, one short run
    ),
    # `uarr up` real time until a signal; the default viewers with it: deploy/test_launcher_viewers.py
    "uarr up": (LAUNCHER, "test_signal_stops_everything_quickly_without_orphans"),
    "uarr up --no-viewers": (LAUNCHER, "test_signal_stops_everything_quickly_without_orphans"),
    "uarr up --profile sim-can --scenario step_dry --record runs/1": (
        "tests/test_sim_can.py",
        "test_sim_can_scenario_runs_closed_loop_through_the_bus",
    ),
    "uarr up --rt-priority 20": (  # skipped where SCHED_FIFO is not permitted
        LAUNCHER,
        "test_rt_priority_runs_the_hub_and_the_control_path_under_sched_fifo_and_the_rest_below",
    ),
    "uarr up --scenario mu_step --controller hcc_mu --lockstep --site-map maps/site1": (
        "tests/test_site_map.py",
        "test_a_second_session_starts_from_the_first_ones_map",
    ),
    "uarr up --site deploy/sites/three_lanes.toml --lockstep": (
        "tests/test_site_rollers.py",
        "test_three_rollers_complete_their_shares_apart_and_as_they_do_alone",
    ),
    "uarr up --scenario step_dry --record run1": (
        "tests/test_replay.py",
        "test_recorder_killed_with_sigkill_leaves_a_readable_file_missing_at_most_a_second",
    ),
    # the browser tests start the app `uarr view web` starts (python -m uarr.viewer.web.app) with these options;
    # viewer/test_launch.py checks that `uarr view` hands them on
    "uarr view web --endpoint tcp/127.0.0.1:7447 --port 8080 --scenario step_dry --target-passes 4": (
        BROWSER,
        "test_page_draws_the_roller_and_the_coverage_map_grows_as_it_moves",
    ),
    "uarr view web --endpoint tcp/127.0.0.1:7447 --vehicles roller1,roller2,roller3": (
        BROWSER,
        "test_site_page_shows_two_rollers_the_combined_coverage_and_the_adhesion_map",
    ),
    "uarr view rerun --endpoint tcp/127.0.0.1:7447 --rrd session.rrd": (
        "tests/test_replay.py",
        "test_replay_at_10x_drives_the_rerun_viewer_and_export_rrd_verifies",
    ),
    "uarr view foxglove --endpoint tcp/127.0.0.1:7447 --port 8765": (
        "viewer/foxglove/test_live.py",
        "test_the_live_server_advertises_the_channels_and_streams_subscribed_messages",
    ),
    ".venv/bin/rerun rrd verify session.rrd": (
        "tests/test_replay.py",
        "test_replay_at_10x_drives_the_rerun_viewer_and_export_rrd_verifies",
    ),
    # the identification: a 14 s drive and 1-2 generations in the default run, the full recovery in the marked test
    "uarr record-drive --scenario commissioning_drive --params $R --out drive_a.mcap": (
        IDENTIFY,
        "test_smoke_record_identify_resume_validate",
    ),
    "uarr record-drive --scenario commissioning_drive --params $R --seed 902 --out drive_b.mcap": (
        IDENTIFY,
        "test_smoke_record_identify_resume_validate",
    ),
    "uarr identify drive_a.mcap --out identified.toml": (
        IDENTIFY,
        "test_identification_recovers_perturbed_parameters_and_validates",
    ),
    "uarr validate drive_b.mcap --params identified.toml --out validation/": (
        IDENTIFY,
        "test_identification_recovers_perturbed_parameters_and_validates",
    ),
}

NOT_RUN = {  # command -> why no test runs it (its parse check runs all the same)
    "python3 -m venv .venv": "installation: what .ci/run does on a fresh machine; it would replace the tests' venv",
    ".venv/bin/pip install -e .": "installation: .ci/run installs the same project, with the test extras",
    ".venv/bin/pip install -e '.[test]'": (
        "installation: what .ci/run runs (tests/test_layout.py keeps the line equal to .ci/run's)"
    ),
    ".venv/bin/python -m pytest -q": (
        "the test suite itself: .ci/run runs this line verbatim "
        "(tests/test_layout.py::test_ci_runs_the_readme_test_command keeps it so)"
    ),
    "uarr calibrate --seeds 5": (
        "the one-off disturbance calibration, a search over closed-loop matrices; its result is frozen in the scenarios"
    ),
    "uarr build": (
        "compiles the NMPC's four rollout variants: ~3 min on a cold cache (measured here); every closed-loop test "
        "builds the same rollouts through Nmpc"
    ),
    "uarr up --profile vehicle": (
        "needs the roller (socketcan can0, its sensors); the launcher's plan and every service's config for the "
        "profile are checked here"
    ),
    'uarr service control --set controller=\\"lqr\\"': (
        "one service process, running until stopped, on the default endpoint 7447; its parse and its config with the "
        "--set are checked here, and every stack test starts the services this way"
    ),
    "python bench/faults.py --out bench/results/faults.json": (
        "the fault matrix, ~7 min as root (netns, tmpfs); tests/test_faults.py (closed_loop) runs 7 of its rows"
    ),
    "python bench/command_gate.py --out bench/results/command_gate.json": (
        "a ~13 min benchmark; tests/test_bench_figures.py keeps the README's block equal to its last JSON"
    ),
    "python bench/rss_burst.py --malloc-env MALLOC_ARENA_MAX=2 MALLOC_MMAP_THRESHOLD_=131072 --out "
    "bench/results/rss_burst.json": (
        "a ~30 s memory benchmark (figures belong to benchmarks, not tests); tests/test_bench_figures.py keeps the "
        "README's block equal to its last JSON"
    ),
    "python bench/fuzz.py > bench/results/fuzz.json": (
        "~3 min, 10^5 examples per type; the fuzz-marked tests fuzz every decoder with 10^4"
    ),
    ".venv/bin/rerun session.rrd": "opens the rerun viewer's window (a display, interactive)",
    ".venv/bin/python bench/identifiability.py": (
        "a benchmark (one drive and its Fisher information per variant), not a pass/fail check; "
        "bench/identification.py runs it for the README's block"
    ),
    ".venv/bin/python bench/identifiability.py --mu-variation 0.01": (
        "the same benchmark on a pad with 1 % mu variation; bench/identification.py runs it for the README's block"
    ),
}

KNOWN_FAILURES: dict[str, str] = {}  # command (README text) -> what fails (a strict xfail until the README is fixed)


def _known(cmd: Command) -> list[Any]:
    why = KNOWN_FAILURES.get(cmd.text)
    return [pytest.mark.xfail(reason=why, strict=True, raises=AssertionError)] if why else []


def _id(cmd: Command) -> str:
    return f"L{cmd.line}:{' '.join(cmd.argv)[:70]}"


REPO_ENTRIES = ("bench", "deploy", "services", "shared", "tests", "viewer", "README.md", "pyproject.toml", "setup.py")


@pytest.fixture
def mirror(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A working folder that looks like the repository (its top level linked) but writes into a temp folder."""
    for name in REPO_ENTRIES:  # never an output folder (out/, runs/): what the commands write stays in tmp_path
        if (ROOT / name).exists():
            (tmp_path / name).symlink_to(ROOT / name)
    monkeypatch.chdir(tmp_path)
    return tmp_path


@pytest.mark.timeout(300)
@pytest.mark.parametrize("cmd", [pytest.param(c, id=_id(c), marks=_known(c)) for c in COMMANDS])
def test_readme_command_parses(cmd: Command, mirror: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    done = parse_check(cmd, monkeypatch)
    print(f"\n{cmd}\n  checked: {'; '.join(done)}")


def test_every_fenced_command_is_run_or_listed() -> None:
    lists = RUN_HERE | RUN_ELSEWHERE | NOT_RUN
    missing = sorted({str(c) for c in FENCED if c.text not in lists})
    assert not missing, "README commands that no test runs and no list names (RUN_HERE, RUN_ELSEWHERE, NOT_RUN):\n" + (
        "\n".join(missing)
    )
    twice = sorted(
        set(RUN_HERE) & set(RUN_ELSEWHERE) | set(RUN_HERE) & set(NOT_RUN) | set(RUN_ELSEWHERE) & set(NOT_RUN)
    )
    assert not twice, f"on more than one list: {twice}"


def test_the_lists_name_only_commands_the_readme_has() -> None:
    texts = {c.text for c in COMMANDS}
    stale = sorted(k for k in [*RUN_HERE, *RUN_ELSEWHERE, *NOT_RUN, *KNOWN_FAILURES] if k not in texts)
    assert not stale, f"list entries the README no longer has (remove or update them): {stale}"
    here = {n for n, f in globals().items() if n.startswith("test_") and callable(f)}
    assert set(RUN_HERE.values()) <= here, set(RUN_HERE.values()) - here
    for path, name in RUN_ELSEWHERE.values():
        assert (ROOT / path).is_file(), f"{path}: no such file"
        tree = ast.parse((ROOT / path).read_text())
        names = {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef)}
        assert name in names, f"{path}: no test {name}"
    assert len({c.text for c in FENCED}) >= 40, f"only {len(FENCED)} fenced commands found: is the README parsed?"


def test_the_extraction_reads_the_shell_as_bash_does() -> None:
    env: dict[str, str] = {}
    block = "```bash\nR=a/b.toml    # x\nuarr x --p $R --q \"${R}\" 'lit $R'; uarr y \\\n  --k 'a b' > f  # c#d\n```\n"
    cmds = fenced_commands(block)
    assert [c.argv for c in cmds] == [
        ("uarr", "x", "--p", "a/b.toml", "--q", "a/b.toml", "lit $R"),
        ("uarr", "y", "--k", "a b"),
    ]
    assert cmds[1].redirects == ("> f",) and cmds[0].text == "uarr x --p $R --q \"${R}\" 'lit $R'"
    assert shell_words('a SITE#r1 --s controller=\\"lqr\\" # c', env) == [
        ("a", False), ("SITE#r1", False), ("--s", False), ('controller="lqr"', False)
    ]  # fmt: skip
    with pytest.raises(ValueError, match=r"\$NOPE"):
        shell_words("uarr --x $NOPE", env)
    assert variants("p a.py [--x 1] [--y a|b]") == [
        "p a.py", "p a.py --x 1", "p a.py --y a", "p a.py --y b", "p a.py --x 1 --y a", "p a.py --x 1 --y b"
    ]  # fmt: skip
    spans = inline_spans("see `uarr up\n--lockstep` and `kill -9`; ``uarr a`b``\n\n```bash\n`uarr no`\n```\n")
    assert spans == [(1, "uarr up --lockstep"), (2, "uarr a`b")]


# --------------------------------------------------------------------------------------------------------------
# The commands run here: the README's argv, with only what a test must change (a short scenario, a free
# loopback endpoint, viewers off, a placeholder filled in)
# --------------------------------------------------------------------------------------------------------------


def readme(text: str) -> list[str]:
    """The argv (after ``uarr``) of the fenced command written ``text``."""
    hits = [c for c in FENCED if c.text == text]
    assert hits, f"the README no longer has: {text}"
    name, argv = program(hits[0].argv)
    assert name == "uarr", text
    return argv


def swap(argv: list[str], old: str, new: str) -> list[str]:
    assert old in argv, (old, argv)
    return [new if a == old else a for a in argv]


def uarr(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    from uarr.deploy.cli import main

    rc = main(argv)
    cap = capsys.readouterr()
    return rc, cap.out + cap.err


def endpoint() -> str:
    from uarr.deploy.harness import free_port

    return f"tcp/127.0.0.1:{free_port()}"


CHEAP = [k for k, v in RUN_HERE.items() if v == "test_cheap_commands_run"]


@pytest.mark.timeout(300)
@pytest.mark.parametrize("text", CHEAP)
def test_cheap_commands_run(text: str, mirror: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from uarr.deploy.harness import short_scenario

    argv = readme(text)
    if argv[0] == "sim":
        argv = swap(argv, "step_dry", str(short_scenario(mirror, "step_dry", length_m=3.0)))
    if argv[0] == "replay":
        argv = [*swap(argv, "FILE", str(ROOT / GOLDEN)), "--endpoint", endpoint()]  # never the default 7447
    rc, out = uarr(argv, capsys)
    assert rc == 0, f"uarr {' '.join(argv)}: exit {rc}\n{out[-3000:]}"
    if "--out" in argv:
        assert (mirror / argv[argv.index("--out") + 1]).is_file(), out
    if argv[0] == "scenarios":
        from uarr.shared.scenarios import shipped_scenarios

        assert all(n in out for n in shipped_scenarios()), out
    if argv[0] == "plan":
        from uarr.shared.plan import read_plan_csv

        plan = read_plan_csv(str(mirror / "site.csv"))
        assert plan.target_passes == 4 and len(plan.points_xy_m) > 100


RECORD = "uarr up --scenario mu_step --controller hcc_mu --lockstep --record out/session"


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    """The block's first line (mu_step cut to 12 m; viewers off, a free endpoint): the session it records."""
    from uarr.deploy.harness import short_scenario, start_stack, stop_stack

    tmp = tmp_path_factory.mktemp("recording")
    up = swap(readme(RECORD), "mu_step", str(short_scenario(tmp, "mu_step", length_m=12.0)))
    with contextlib.chdir(tmp):  # out/session is relative
        proc = start_stack(up[1:], endpoint=endpoint())  # viewers off; the rerun bridge still writes session.rrd
        try:
            proc.wait(timeout=420)
        finally:
            rc, out = stop_stack(proc)
    assert rc == 0, f"uarr {' '.join(up)}: exit {rc}\n{out[-3000:]}"
    rec = tmp / "out" / "session" / "session-0000.mcap"
    assert rec.is_file(), sorted(p.name for p in rec.parent.iterdir())
    return rec, out


@pytest.mark.closed_loop
@pytest.mark.timeout(600)
def test_recording_block_records(recording: tuple[Path, str]) -> None:
    """`uarr up --scenario mu_step --controller hcc_mu --lockstep --record out/session` (and so the same line
    without --record) completes with a readable recording."""
    assert readme("uarr up --scenario mu_step --controller hcc_mu --lockstep") == readme(RECORD)[:-2]
    from uarr.services.recorder.mcapio import recording_info

    assert recording_info(recording[0]).count > 1000


@pytest.mark.closed_loop
@pytest.mark.timeout(600)
def test_recording_block_session_rrd_verifies(recording: tuple[Path, str]) -> None:
    """--record also writes DIR/session.rrd (the rerun bridge): `rerun rrd verify` accepts it."""
    rec, out = recording
    rerun = Path(sys.executable).with_name("rerun")
    v = subprocess.run([str(rerun), "rrd", "verify", str(rec.parent / "session.rrd")], capture_output=True, text=True)
    stopping = [ln for ln in out.splitlines() if "launcher" in ln and ("started view" in ln or "killed" in ln)]
    assert v.returncode == 0, v.stderr[-1000:] + "\n" + "\n".join(stopping[-20:])


@pytest.mark.closed_loop
@pytest.mark.timeout(300)
def test_recording_block_replays(recording: tuple[Path, str], capsys: pytest.CaptureFixture[str]) -> None:
    argv = readme("uarr replay out/session/session-0000.mcap --speed 10")
    rc, out = uarr([*swap(argv, "out/session/session-0000.mcap", str(recording[0])), "--endpoint", endpoint()], capsys)
    assert rc == 0 and re.search(r"replayed [1-9]\d* samples", out), out[-2000:]


@pytest.mark.closed_loop
@pytest.mark.timeout(300)
def test_recording_block_process_replays(recording: tuple[Path, str], capsys: pytest.CaptureFixture[str]) -> None:
    rc, out = uarr(swap(readme("uarr process-replay FILE"), "FILE", str(recording[0])), capsys)
    assert rc == 0 and "process replay: PASS" in out, out[-3000:]


@pytest.mark.closed_loop
@pytest.mark.timeout(300)
def test_recording_block_reports(recording: tuple[Path, str], mirror: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc, out = uarr(swap(readme("uarr report FILE... --out out/rep"), "FILE...", str(recording[0])), capsys)
    assert rc == 0 and (mirror / "out" / "rep" / "results.json").is_file(), out[-3000:]
    assert "mu_step_short / hcc_mu: lateral RMSE" in out, out[-2000:]


@pytest.mark.closed_loop
@pytest.mark.timeout(300)
def test_recording_block_exports_for_foxglove(recording: tuple[Path, str], capsys: pytest.CaptureFixture[str]) -> None:
    from mcap.reader import make_reader

    argv = readme("uarr export-mcap out/session/session-0000.mcap --out out/session/foxglove.mcap")
    out = recording[0].parent / "foxglove.mcap"
    argv = swap(swap(argv, "out/session/session-0000.mcap", str(recording[0])), "out/session/foxglove.mcap", str(out))
    rc, text = uarr(argv, capsys)
    assert rc == 0 and out.is_file(), text[-2000:]
    with out.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and any(c.message_encoding == "json" for c in summary.channels.values()), text


MISSION = [k for k, v in RUN_HERE.items() if v == "test_mission_lines_run_against_a_live_stack"]
MODE_AFTER = {"load_path": "idle", "arm": "armed", "start": "running", "pause": "paused", "stop": "stopped",
              "clear_stop": "idle"}  # fmt: skip


@pytest.mark.closed_loop
@pytest.mark.timeout(600)
def test_mission_lines_run_against_a_live_stack(mirror: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`uarr up` (real time, no scenario: mission calls drive it), then the README's mission lines in order as
    an operator types them, each a client on the stack's endpoint; every call is answered ok and leaves the
    mission in the mode it names. lanes.csv: a one-lane plan from `uarr plan`."""
    from uarr.deploy.harness import Watch, start_stack, stop_stack

    rc, out = uarr(["plan", "--width", "2.13", "--length", "6", "--passes", "2", "--out", "lanes.csv"], capsys)
    assert rc == 0, out
    ep = endpoint()
    proc = start_stack(readme("uarr up")[1:], endpoint=ep)
    watch = Watch(ep)
    try:
        watch.open()
        deadline = time.monotonic() + 180
        while "alive/control" not in watch.alive() or not watch.of("mission/state"):  # control's loop is running
            assert time.monotonic() < deadline and proc.poll() is None, "the stack never came up"
            time.sleep(0.2)
        modes, late = [], ""
        for text in MISSION:
            argv = [*readme(text), "--endpoint", ep]
            rc, out = uarr(argv, capsys)
            if rc != 0 and argv[1] == "load_path" and "no reply" in out:
                # control builds its controller at start (warm_up) and the command waits 30 s: a late answer is a
                # failure, reported after the other lines have been checked; the path must still arrive
                late, until = out.strip(), time.monotonic() + 60
                while not [s for s in watch.of("mission/state") if getattr(s, "path_name", "") == "lanes"]:
                    assert time.monotonic() < until, f"{late}; and the path never loaded"
                    time.sleep(0.2)
                modes.append(("load_path", "idle"))
                continue
            assert rc == 0, f"uarr {' '.join(argv)}: exit {rc}: {out}"
            mode = re.search(r"\(mode (\w+)\)", out)
            modes.append((argv[1], mode.group(1) if mode else out))
        assert modes == [(a, MODE_AFTER[a]) for a, _ in modes], modes
        assert proc.poll() is None, "the stack is still up"
    finally:
        watch.close()
        rc, out = stop_stack(proc)
    assert rc == 130, f"uarr up ended on SIGINT with exit {rc}\n{out[-3000:]}"
    if late:
        pytest.fail(f"the first `uarr mission load_path` got no reply within the command's wait: {late}")


@pytest.mark.closed_loop
@pytest.mark.timeout(600)
def test_wait_for_holds_the_roller_until_the_client_is_there(mirror: Path) -> None:
    """`uarr up --scenario step_dry --wait-for office` (step_dry cut to 4 m): nothing moves while no client holds
    alive/office; once one does, the scenario runs to its end (exit 0)."""
    from uarr.deploy.harness import Watch, short_scenario, start_stack, stop_stack

    argv = readme("uarr up --scenario step_dry --wait-for office")
    argv = swap(argv, "step_dry", str(short_scenario(mirror, "step_dry", length_m=4.0)))
    ep = endpoint()
    proc = start_stack(argv[1:], endpoint=ep)
    watch = Watch(ep)
    try:
        watch.open()
        deadline = time.monotonic() + 180
        while "alive/control" not in watch.alive():
            assert time.monotonic() < deadline and proc.poll() is None, "the stack never came up"
            time.sleep(0.2)
        time.sleep(3.0)
        assert proc.poll() is None and not watch.of("sim/truth"), "the simulator started without the office"
        watch.declare_alive("office")
        proc.wait(timeout=300)
    finally:
        rc, out = stop_stack(proc)
        watch.close()
    assert rc == 0, f"uarr {' '.join(argv)}: exit {rc}\n{out[-3000:]}"
    assert watch.of("sim/truth"), "the roller ran once the office was there"
