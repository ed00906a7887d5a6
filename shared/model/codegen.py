"""Ahead-of-time compilation of CasADi functions, cached on disk.

The NMPC's rollout with its sensitivities is ~37k virtual-machine instructions per interval: 6-7 ms in
CasADi's interpreter, 0.5 ms compiled. Compiling takes ~10 s, so it is done once and cached under
``$UARR_CACHE_DIR`` (default ``~/.cache/uarr``), keyed by the hash of the generated C source: a changed
model or parameter set gives a new key, an unchanged one loads at once. ``uarr build`` fills the cache
ahead of deployment. Without a C compiler the interpreted function is used (same results, slower).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca


def cache_dir() -> Path:
    return Path(os.environ.get("UARR_CACHE_DIR", Path.home() / ".cache" / "uarr"))


NATIVE = ("-O2", "-march=native")  # for the machine that runs it (the NMPC's rollout; see ``isa_key``)


def isa_key() -> str:
    """What code built with ``-march=native`` depends on: the CPU's instruction-set flags (Linux), so that a
    cache carried to another CPU builds anew instead of loading code that may not run there."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(("flags", "Features")):
                return hashlib.sha256(line.encode()).hexdigest()[:12]
    except OSError:
        pass
    return "unknown-cpu"


def compiler() -> str | None:
    """The C compiler to use (``$CC`` or gcc/cc on PATH), or None."""
    for cand in (os.environ.get("CC"), "gcc", "cc"):
        if cand and shutil.which(cand):
            return cand
    return None


# what this process has compiled already, by function object (kept alive here, so an id is never reused):
# generating the C source to find the disk cache's key costs 20-100 ms, which a run of a few seconds notices
_LOADED: dict[tuple[int, tuple[str, ...]], tuple[ca.Function, ca.Function]] = {}


def compiled(fn: ca.Function, *, flags: tuple[str, ...] = ("-O2",), enabled: bool = True) -> tuple[ca.Function, bool]:
    """``fn`` compiled to a shared library (cached), or ``fn`` itself when compiling is off or impossible.

    Returns the function and whether it is the compiled one. Compilation errors are not swallowed
    silently: they raise, naming the compiler's output, since a broken toolchain should be fixed.
    """
    cc = compiler()
    if not enabled or cc is None:
        return fn, False
    hit = _LOADED.get((id(fn), flags))
    if hit is not None and hit[0] is fn:
        return hit[1], True
    out = _compile(fn, cc, flags)
    if len(_LOADED) >= 64:  # bounded: a caller that builds a new function per instance must not grow it
        del _LOADED[next(iter(_LOADED))]
    _LOADED[(id(fn), flags)] = (fn, out)
    return out, True


def _compile(fn: ca.Function, cc: str, flags: tuple[str, ...]) -> ca.Function:
    name = fn.name()
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / f"{name}.c"
        gen = ca.CodeGenerator(src.name, {"with_header": False})
        gen.add(fn)
        cwd = os.getcwd()
        try:
            os.chdir(tmp)
            gen.generate()
        finally:
            os.chdir(cwd)
        code = src.read_bytes()
        native = (isa_key() if any(f.startswith("-march=native") for f in flags) else "").encode()
        key = hashlib.sha256(
            code + " ".join(flags).encode() + str(getattr(ca, "__version__", "")).encode() + native
        ).hexdigest()[:20]
        target = cache_dir() / f"{name}_{key}.so"
        if not target.exists():
            target.parent.mkdir(parents=True, exist_ok=True)
            out = Path(tmp) / "lib.so"
            r = subprocess.run(
                [cc, "-shared", "-fPIC", *flags, str(src), "-o", str(out), "-lm"], capture_output=True, text=True
            )
            if r.returncode != 0:
                raise RuntimeError(f"compiling {name} with {cc} failed:\n{r.stderr[-2000:]}")
            part = target.with_suffix(f".{os.getpid()}.part")
            shutil.copyfile(out, part)
            os.replace(part, target)  # atomic: concurrent builders never load a half-written library
    return ca.external(name, str(target))
