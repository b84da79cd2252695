"""CasADi functions compiled to C with the system compiler, cached on disk, called through ctypes.

:func:`compiled` turns a :class:`casadi.Function` of dense inputs and outputs into a :class:`CompiledFunction`:
CasADi writes its C code, the system C compiler (``$CC``, else ``cc``) builds a shared library, and
the library is kept under ``~/.cache/ava-drake/casadi/`` (``$XDG_CACHE_HOME`` if set), named by the
SHA-256 of the generated source and the compiler command. The source encodes the whole expression
graph (the model's numbers included), so the hash is the model's: a changed assembly, ``dt`` or horizon
is a new file, the same model is built once per machine. A library is written to a temporary name and
renamed into place, so concurrent builders (pytest-xdist) never see half a file.

Calling it through ctypes with preallocated numpy buffers costs a few microseconds, against ~0.4 ms for
the same graph in CasADi's virtual machine plus the ``DM`` conversions (measured, ``benchmarks/mpc_step.py``).
Without a compiler, or if the build fails, :func:`compiled` warns once (one line) and returns a wrapper
around the CasADi VM with the same call signature: slower, same numbers up to rounding.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

import casadi as ca
import numpy as np

__all__ = ["CompiledFunction", "VmFunction", "cache_dir", "compiled"]

CFLAGS = ("-O2", "-shared", "-fPIC", "-fno-math-errno")  # no -ffast-math: IEEE results, reproducible


def cache_dir() -> Path:
    """Where compiled libraries are kept: ``$XDG_CACHE_HOME/ava-drake/casadi`` (default ``~/.cache``)."""
    root = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(root) / "ava-drake" / "casadi"


class CompiledFunction:
    """A compiled CasADi function of dense inputs: ``f(*arrays) -> output 0`` as a flat float64 array (a view of
    one buffer that the next call overwrites: copy what you keep)."""

    def __init__(self, lib_path: Path, name: str, fn: ca.Function):
        self.path = lib_path
        self._lib = ctypes.CDLL(str(lib_path))
        self._fn = getattr(self._lib, name)
        dp = ctypes.POINTER(ctypes.c_double)
        ip = ctypes.POINTER(ctypes.c_longlong)
        self._fn.argtypes = [ctypes.POINTER(dp), ctypes.POINTER(dp), ip, dp, ctypes.c_int]
        self._fn.restype = ctypes.c_int
        self.n_in = [fn.nnz_in(i) for i in range(fn.n_in())]
        self.n_out = fn.nnz_out(0)
        sz_arg, sz_res, sz_iw, sz_w = fn.sz_arg(), fn.sz_res(), fn.sz_iw(), fn.sz_w()
        self._in = [np.zeros(n) for n in self.n_in]
        self._out = np.zeros(self.n_out)
        self._iw = np.zeros(max(sz_iw, 1), dtype=np.int64)
        self._w = np.zeros(max(sz_w, 1))
        self._arg = (dp * max(sz_arg, len(self.n_in)))()
        self._res = (dp * max(sz_res, 1))()
        for i, buf in enumerate(self._in):
            self._arg[i] = buf.ctypes.data_as(dp)
        self._res[0] = self._out.ctypes.data_as(dp)
        self._iw_p = self._iw.ctypes.data_as(ip)
        self._w_p = self._w.ctypes.data_as(dp)

    def __call__(self, *args: np.ndarray) -> np.ndarray:
        for buf, a in zip(self._in, args, strict=True):
            buf[:] = np.ravel(a, order="F")  # CasADi's dense layout is column-major
        if self._fn(self._arg, self._res, self._iw_p, self._w_p, 0) != 0:
            raise RuntimeError(f"compiled CasADi function {self.path.name} failed")
        return self._out


class VmFunction:
    """The same call signature on CasADi's virtual machine (no compiler)."""

    def __init__(self, fn: ca.Function):
        self._fn = fn
        self._shapes = [(fn.size1_in(i), fn.size2_in(i)) for i in range(fn.n_in())]
        self.path = None

    def __call__(self, *args: np.ndarray) -> np.ndarray:
        ins = [np.reshape(np.asarray(a, dtype=float), s, order="F") for a, s in zip(args, self._shapes, strict=True)]
        return np.array(self._fn(*ins).nonzeros())


_warned = False


def _warn_once(msg: str) -> None:
    global _warned
    if not _warned:
        warnings.warn(msg, RuntimeWarning, stacklevel=3)
        _warned = True


def _build(cc: str, src: Path, d: Path, lib: Path) -> str | None:
    """Compile ``src`` into ``lib`` (atomically); None when done, else the first line of the error."""
    part = None
    try:
        d.mkdir(parents=True, exist_ok=True)
        fd, part = tempfile.mkstemp(suffix=".so.part", dir=d)
        os.close(fd)
        subprocess.run([cc, *CFLAGS, "-o", part, str(src), "-lm"], check=True, capture_output=True)
        os.replace(part, lib)
        return None
    except subprocess.CalledProcessError as e:
        lines = (e.stderr or b"").decode(errors="replace").strip().splitlines()
        return lines[0] if lines else f"exit code {e.returncode}"
    except OSError as e:
        return str(e)
    finally:
        if part is not None and Path(part).exists():
            Path(part).unlink()


def compiled(fn: ca.Function) -> CompiledFunction | VmFunction:
    """``fn`` compiled and cached (see the module docstring), or on CasADi's VM with one warning if it cannot be."""
    cc = os.environ.get("CC") or "cc"
    if shutil.which(cc) is None:
        _warn_once(f"ava-drake: no C compiler ('{cc}'): the MPC's CasADi functions run on CasADi's VM (slower)")
        return VmFunction(fn)
    name = fn.name()
    with tempfile.TemporaryDirectory() as tmp:
        src_name = f"{name}.c"
        cg = ca.CodeGenerator(src_name, {"with_header": False, "casadi_int": "long long int"})
        cg.add(fn)
        cg.generate(tmp + os.sep)
        src = Path(tmp, src_name).read_bytes()
        key = hashlib.sha256(src + repr((cc, CFLAGS, ca.__version__)).encode()).hexdigest()[:24]
        d = cache_dir()
        lib = d / f"{name}_{key}.so"
        if not lib.exists():
            error = _build(cc, Path(tmp, src_name), d, lib)
            if error is not None:
                _warn_once(f"ava-drake: compiling {name} failed ({error}): CasADi's VM is used (slower)")
                return VmFunction(fn)
    return CompiledFunction(lib, name, fn)
