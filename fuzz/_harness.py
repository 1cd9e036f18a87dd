"""What every harness of this folder shares: the import paths, atheris instrumentation of
Tandem's own code, and the libFuzzer entry point.

A harness is a file ``fuzz_<target>.py`` with a ``TestOneInput(data: bytes)`` that returns
normally for every input — a documented error (the module's own error type, with a reason)
counts as a normal return; any other exception escaping is a crash. Run as a script it is
an atheris fuzzer (libFuzzer options pass through); imported (tests/unit/test_fuzz_smoke.py,
tests/unit/test_fuzz_regressions.py) it is a plain function.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
from pathlib import Path

# One BLAS thread, set before numpy loads: the harnesses solve small matrices (the LQR's Riccati
# equation when a scenario names it) and OpenBLAS' worker threads, spinning for a CPU on a busy
# machine, made a 12x12 triangular solve 60x slower (1.2 ms against 20 us) and the scenario
# harness 5x slower. A fuzzer wants executions per second, not threads.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
for p in (str(ROOT), str(HERE)):
    if p not in sys.path:
        sys.path.insert(0, p)

CORPUS = HERE / "corpus"
REGRESSIONS = HERE / "regressions"
# Tandem's packages, instrumented for coverage when a harness runs as a fuzzer. numba-compiled
# kernels are left alone (numba compiles from bytecode and must not see atheris' hooks).
PACKAGES = ["onboard", "sim_vehicle", "gcs", "tests.support"]


def _numba_modules() -> list[str]:
    """Modules of PACKAGES that import numba (found by their source, so a new kernel
    module is excluded without a list to keep up to date)."""
    found = []
    for top in ("onboard", "sim_vehicle", "gcs"):
        for f in (ROOT / top).rglob("*.py"):
            text = f.read_text(encoding="utf-8", errors="replace")
            if "import numba" in text or "from numba" in text:
                found.append(".".join(f.relative_to(ROOT).with_suffix("").parts))
    return found


def fuzzing(name: str) -> bool:
    """True when the harness module `name` runs as the fuzzer (``python fuzz/fuzz_x.py``)."""
    return name == "__main__"


@contextlib.contextmanager
def instrumented(name: str, extra: tuple[str, ...] = (), only: tuple[str, ...] | None = None):
    """Wrap the harness' imports of the code under test: instrumented when fuzzing.
    `only`: these packages instead of PACKAGES (a harness that drives a simulation
    instruments the code under test, not the simulator around it: faster, and its coverage
    is the signal that matters)."""
    if not fuzzing(name):
        yield
        return
    import atheris
    include = list(only) if only is not None else PACKAGES + list(extra)
    with atheris.instrument_imports(include=include, exclude=_numba_modules()):
        yield


_TMP: tempfile.TemporaryDirectory | None = None


def scratch_file(name: str, data: bytes) -> Path:
    """`data` written to a file of this process' scratch directory (the loaders take paths)."""
    global _TMP
    if _TMP is None:
        _TMP = tempfile.TemporaryDirectory(prefix="tandem-fuzz-")
    path = Path(_TMP.name) / name
    path.write_bytes(data)
    return path


def load_or_refuse(name: str, data: bytes, load):
    """`load(path)` of `data` written as the file `name`; None when the loader refused it, which
    it must do with onboard.config.ConfigError and a reason (the file loaders' contract).
    ConfigError is imported here, not at the top: the harness' instrumented import loads it."""
    from onboard.config import ConfigError
    path = scratch_file(name, data)
    try:
        return load(path)
    except ConfigError as exc:
        assert exc.reason, exc
        return None


def main(test_one_input, target: str) -> None:
    """The fuzzer: ``python fuzz/fuzz_<target>.py [libFuzzer options] [corpus dirs]``.

    With no corpus directory given, fuzzes from out/fuzz/corpus/<target> (new inputs go
    there) seeded by the committed fuzz/corpus/<target>; crashes are written under
    out/fuzz/ (libFuzzer's ``-artifact_prefix``).
    """
    import atheris
    argv = list(sys.argv)
    if not any(not a.startswith("-") for a in argv[1:]):
        work = ROOT / "out" / "fuzz" / "corpus" / target
        work.mkdir(parents=True, exist_ok=True)
        argv += [str(work), str(CORPUS / target)]
    if not any(a.startswith("-artifact_prefix=") for a in argv[1:]):
        art = ROOT / "out" / "fuzz" / "artifacts"
        art.mkdir(parents=True, exist_ok=True)
        argv.append(f"-artifact_prefix={art}/{target}-")
    os.environ.setdefault("PYTHONHASHSEED", "0")
    atheris.Setup(argv, test_one_input)
    atheris.Fuzz()
