"""Compile CasADi functions to a shared library in a content-hash cache and load them back.

A library is named after the SHA-256 of its C source and the compiler command, so a changed
function never reuses a stale build (a ``.so`` rebuilt at the same path while loaded would keep the
old code).  Each library has a stamp (size and SHA-256, written after it) and is loaded only if it
matches, so a truncated or altered file is rebuilt instead of crashing the process.  A cache that
cannot be written gives a temporary one; with no working C compiler the functions run in CasADi's
virtual machine.  Each case gives one warning line per process.
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import errno
import hashlib
import math
import operator
import os
import platform
import shutil
import signal
import stat
import subprocess
import tempfile
import threading
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path

import casadi as ca
import numpy as np

from pbsm import atomic

__all__ = [
    "AVX2_FLAGS",
    "CFLAGS",
    "host_flags",
    "build_library",
    "CompileWarning",
    "cache_dir",
    "c_compiler",
    "compile_timeout_s",
    "generate_source",
    "LOOP_NONFINITE",
    "LOOP_INPUT_NONFINITE",
    "loop_source",
    "finite_source",
    "nonfinite_constants_stay_inside",
    "compile_functions",
    "compile_loop",
    "LoopSteps",
    "step_count",
    "array_address",
    "BufferedCall",
]

AVX2_FLAGS = ("-mavx2", "-mno-fma")
"""The flags :func:`host_flags` adds on an x86-64 processor with AVX2.  AVX's three-operand instructions
spare the register copies of SSE's two-operand ones (the closed-loop step 3 % faster, 11 % fewer
instructions), and :mod:`pbsm.lanes` runs four runs in one AVX register.  ``-mno-fma``: AVX2 alone
brings no fused multiply-add, but the processors that have it have FMA too, and with ``-mfma`` GCC 12
fused a multiplication into an addition even under ``-ffp-contract=off`` (its vectoriser's fmaddsub
pattern), which moved a state of the 10 s circle by 2.8e-17; without FMA the results are the portable
build's bit for bit (tested)."""


_CPUINFO = Path("/proc/cpuinfo")


def host_flags() -> tuple[str, ...]:
    """The flags that fit this processor: :data:`AVX2_FLAGS` on x86-64 with AVX2 (Linux's
    ``/proc/cpuinfo``), else none.  A library's cache name holds the whole command, so a cache shared
    with a machine without AVX2 gives that machine a library of its own, never this one."""
    if platform.machine().lower() not in ("x86_64", "amd64"):
        return ()
    try:
        text = _CPUINFO.read_text(errors="replace")
    except OSError:
        return ()
    flags = next((line.split(":", 1)[1].split() for line in text.splitlines() if line.startswith("flags")), [])
    return AVX2_FLAGS if "avx2" in flags else ()


# -fno-semantic-interposition and -std=gnu89 (CasADi's pre-C99 branch: fmax/fmin as comparisons) let the
# helpers inline instead of going through the PLT; -fno-math-errno an inline sqrt.  No -march=native
# (which brings FMA, see AVX2_FLAGS); the processor's flags are host_flags(), and a cached library may
# be shared across machines because its name holds them.  Results are bit-identical to -O2 -std=c99.
# Nothing that assumes finite maths or drops the floating-point flags (-ffast-math, -ffinite-math-only,
# -fno-trapping-math): the compiled loop relies on both to know its outputs are finite (loop_source).
CFLAGS = ("-O3", "-fPIC", "-shared", "-std=gnu89", "-fno-semantic-interposition", "-fno-math-errno", *host_flags())
_warned: set[str] = set()
_temp_cache: Path | None = None


class CompileWarning(UserWarning):
    """The functions run somewhere other than the build cache: a temporary cache or the CasADi VM."""


def cache_dir() -> Path:
    """The build cache: ``$PBSM_CACHE_DIR`` or ``~/.cache/pbsm`` (an empty ``$PBSM_CACHE_DIR`` is unusable)."""
    return Path(os.environ.get("PBSM_CACHE_DIR", Path.home() / ".cache" / "pbsm"))


def c_compiler() -> str | None:
    """The C compiler to use (``$CC`` or ``gcc`` or ``cc``), or ``None`` when there is none.

    A ``$CC`` that is not a command that can be run is reported (one :class:`CompileWarning`) and
    ``gcc`` or ``cc`` used instead.  Setting ``PBSM_NO_COMPILE=1`` forces the virtual machine.
    """
    if os.environ.get("PBSM_NO_COMPILE") == "1":
        return None
    asked = os.environ.get("CC")
    found = next((cand for cand in ("gcc", "cc") if shutil.which(cand)), None)
    if asked and shutil.which(asked):
        return asked
    if asked:
        instead = f"building with {found}" if found else "no other C compiler found"
        _warn_once("cc", f"CC={asked} is not a command that can be run: {instead}")
    return found


def generate_source(functions: Sequence[ca.Function], libname: str) -> tuple[str, str]:
    """C source and header of ``functions`` in one translation unit named ``libname``."""
    gen = ca.CodeGenerator(f"{libname}.c", {"with_header": True})
    for fn in functions:
        gen.add(fn)
    with tempfile.TemporaryDirectory() as tmp:
        gen.generate(tmp + os.sep)
        return (Path(tmp, f"{libname}.c").read_text(), Path(tmp, f"{libname}.h").read_text())


LOOP_NONFINITE = 2
"""The status a compiled loop (:func:`loop_source`) returns when an output it wrote is not finite."""
LOOP_INPUT_NONFINITE = 3
"""The status of a compiled loop's run of any length (:class:`LoopSteps`) whose outputs are all finite
but an input it reads column by column is not (say a reference that holds a NaN the step ignores; a
held input, such as an infinite limit, does not count)."""
LOOP_SLICE_STEPS = 1 << 17
"""Calls of the step in one call of a compiled loop (:class:`LoopSteps`); a longer run is run in slices
of this many, so that Python sees a Ctrl-C between them: at the step's measured 0.9-1 us a call, about
0.13 s.  A run of one of the paper's experiments (a few tens of thousands of samples) is one slice."""


_CONSUME_NONFINITE = frozenset({ca.OP_LT, ca.OP_LE, ca.OP_EQ, ca.OP_NE, ca.OP_NOT, ca.OP_AND, ca.OP_OR})
"""Operations whose result is finite (0 or 1) whatever their operands: they may read an infinite constant."""


def nonfinite_constants_stay_inside(step: ca.Function) -> bool:
    """Whether no non-finite constant of ``step`` can reach an output: every value it holds is read only by
    comparisons and logical operations (an infinite limit tested with ``x < inf``).  False for a
    function that is not an SX function (nothing to read its instructions from).

    The compiled loop (:func:`loop_source`) relies on it: an infinite constant carried into a result
    raises no floating-point flag, so a step that may do so has its outputs scanned after every run.
    """
    if not step.is_a("SXFunction"):
        return False
    n = step.n_instructions()
    consts = [k for k in range(n) if step.instruction_id(k) == ca.OP_CONST]
    if all(np.isfinite(step.instruction_constant(k)) for k in consts):
        return True
    held: set[int] = set()  # work entries that hold a non-finite constant now (entries are reused)
    for k in range(n):
        op, out = step.instruction_id(k), step.instruction_output(k)
        if op == ca.OP_OUTPUT:
            if step.instruction_input(k)[0] in held:
                return False
            continue
        if op != ca.OP_INPUT and op not in _CONSUME_NONFINITE and held.intersection(step.instruction_input(k)):
            return False
        held.difference_update(out)
        if op == ca.OP_CONST and not np.isfinite(step.instruction_constant(k)):
            held.update(out)
    return True


def finite_source(name: str, real: str = "casadi_real", integer: str = "casadi_int") -> str:
    """C of ``static int {name}_finite(const real* o, integer m)``: whether the ``m`` values at ``o`` are all
    finite, by four sums of ``x - x`` (0 for a finite ``x``, NaN otherwise), which vectorise."""
    return f"""static int {name}_finite(const {real}* o, {integer} m) {{
  /* four sums of x - x (which vectorise, where an OR of comparisons did not): 0 exactly if all are finite */
  {real} d[4] = {{0, 0, 0, 0}};
  {integer} k;
  for (k = 0; k + 4 <= m; k += 4) {{
    d[0] += o[k] - o[k];
    d[1] += o[k + 1] - o[k + 1];
    d[2] += o[k + 2] - o[k + 2];
    d[3] += o[k + 3] - o[k + 3];
  }}
  for (; k < m; k++) d[0] += o[k] - o[k];
  return d[0] + d[1] + d[2] + d[3] == 0;
}}"""


def loop_source(step: ca.Function, n: int, name: str) -> str:
    """C source of ``name``: ``n`` calls of the generated ``step`` (in the same translation unit) in a loop.

    The same function as ``step.mapaccum(n)`` with the first input accumulated from the first output:
    the first input is the initial state, every other input and every output has a column per call,
    and call ``k`` reads state ``k - 1`` (the first input for ``k = 0``) from the first output.  Each
    call writes straight into the outputs; CasADi's code for ``mapaccum`` assembles them in work
    memory and copies them out, which cost about a twentieth of a closed-loop run.  The calling
    convention and the metadata functions are those of CasADi's generated code, so ``ca.external``
    loads it; a missing (NULL) input reads zeros and a missing output is not written, as there.

    ``name`` returns :data:`LOOP_NONFINITE` instead of 0 if an output it wrote is not finite (all
    outputs written all the same), so that its caller need not read the outputs again to know it;
    there it differs from the ``mapaccum``, which returns the NaN without a word: CasADi's own call
    reports any non-zero status as a failed evaluation.  It knows without reading them: IEEE
    arithmetic raises a flag (overflow, division by zero, invalid) whenever an operation on finite
    numbers gives a result that is not finite, so the loop checks that its inputs are finite as it
    reads them, and clears the flags before it starts and tests them after (the caller's flags
    are restored before it returns).  Only a non-finite input, a raised flag (which a finite result
    may also raise, say a discarded branch) or a step whose non-finite constants may reach its
    outputs (:func:`nonfinite_constants_stay_inside`) leads it to scan what it wrote.  A compiler
    told to assume finite maths or to ignore the flags breaks this: check that the loop reports what
    it should before relying on it (as :func:`pbsm.scenarios.simulate.chunk_runner` does).

    The same library exports ``{name}_steps(n, held, arg, res, iw, w, mem)``: the same loop over
    ``n`` calls for any ``n`` (the outputs and the inputs given ``n`` columns), where bit ``i`` of
    ``held`` makes input ``i`` (``i >= 1``) one column that every call reads (:class:`LoopSteps`);
    it returns :data:`LOOP_INPUT_NONFINITE` when all its outputs are finite but an input read
    column by column is not.
    """
    n_in, n_out = step.n_in(), step.n_out()
    for i in range(n_in):
        if step.nnz_in(i) != step.numel_in(i) or step.size2_in(i) != 1:
            raise ValueError(f"input {step.name_in(i)} of {step.name()} is not a dense column; a loop needs one")
    for i in range(n_out):
        if step.nnz_out(i) != step.numel_out(i) or step.size2_out(i) != 1:
            raise ValueError(f"output {step.name_out(i)} of {step.name()} is not a dense column; a loop needs one")
    nx = step.size1_in(0)
    if step.size1_out(0) != nx:
        raise ValueError(f"{step.name()}: its first output has {step.size1_out(0)} rows, its first input {nx}")
    size_in = [step.size1_in(i) for i in range(n_in)]
    size_out = [step.size1_out(i) for i in range(n_out)]
    sp_in = ", ".join(f"{{{size}, {1 if i == 0 else n}, 1}}" for i, size in enumerate(size_in))
    sp_out = ", ".join(f"{{{size}, {n}, 1}}" for size in size_out)
    names_in = "".join(f'    case {i}: return "{step.name_in(i)}";\n' for i in range(n_in))
    names_out = "".join(f'    case {i}: return "{step.name_out(i)}";\n' for i in range(n_out))
    st, ints = step.name(), lambda v: ", ".join(map(str, v))
    # the inputs' finiteness as they are read: x - x is 0 for a finite x and NaN otherwise, summed
    # into one accumulator per entry (independent sums, which vectorise and keep out of the step's way)
    read = "".join(
        f"    if (stride[{i}] && a[{i}]) for (j = 0; j < {size}; j++) acc[j] += a[{i}][j] - a[{i}][j];\n"
        for i, size in enumerate(size_in)
        if i > 0
    )
    scan = 0 if nonfinite_constants_stay_inside(step) else 1
    return f"""
/* {name}: {n} calls of {st}, the state fed back from its first output (pbsm.compile.loop_source) */
#include <fenv.h>
static const casadi_int {name}_sp_in[{n_in}][3] = {{{sp_in}}};
static const casadi_int {name}_sp_out[{n_out}][3] = {{{sp_out}}};
{finite_source(name)}
CASADI_SYMBOL_EXPORT int {name}_steps(casadi_int n, casadi_int held, const casadi_real** arg, casadi_real** res,
                                      casadi_int* iw, casadi_real* w, int mem) {{
  static const casadi_int size_in[{n_in}] = {{{ints(size_in)}}}, size_out[{n_out}] = {{{ints(size_out)}}};
  static const int scan = {scan};  /* 1: a non-finite constant of the step may reach an output unflagged */
  const casadi_real* a[{max(n_in, step.sz_arg())}];
  casadi_real* r[{max(n_out, step.sz_res())}];
  casadi_real state[2][{nx}], acc[{max(size_in)}];
  casadi_int k, i, j, stride[{n_in}];
  int once = 1, per_call, flagged, status = 0;
  fexcept_t saved;
  fegetexceptflag(&saved, FE_ALL_EXCEPT);  /* the caller's flags, given back on every return */
  for (j = 0; j < {max(size_in)}; j++) acc[j] = 0;
  for (i = 0; i < {n_in}; i++) {{
    stride[i] = i > 0 && held >> i & 1 ? 0 : size_in[i];
    if ((i == 0 || !stride[i]) && arg[i]) once &= {name}_finite(arg[i], size_in[i]);  /* read once */
  }}
  feclearexcept(FE_ALL_EXCEPT);
  for (k = 0; k < n; k++) {{
    a[0] = k == 0 ? arg[0] : r[0];
    for (i = 1; i < {n_in}; i++) a[i] = arg[i] ? arg[i] + k * stride[i] : 0;
{read}    r[0] = res[0] ? res[0] + k * size_out[0] : state[k % 2];
    for (i = 1; i < {n_out}; i++) r[i] = res[i] ? res[i] + k * size_out[i] : 0;
    if ({st}(a, r, iw, w, mem)) {{
      status = 1;
      break;
    }}
  }}
  flagged = fetestexcept(FE_OVERFLOW | FE_DIVBYZERO | FE_INVALID);
  per_call = {name}_finite(acc, {max(size_in)});
  if (status == 0 && (scan || flagged || !once || !per_call)) {{  /* else finite inputs, no flag: finite outputs */
    for (i = 0; i < {n_out} && status == 0; i++)
      if (res[i] && !{name}_finite(res[i], n * size_out[i])) status = {LOOP_NONFINITE};
    if (status == 0 && !per_call) status = {LOOP_INPUT_NONFINITE};
  }}
  fesetexceptflag(&saved, FE_ALL_EXCEPT);
  return status;
}}
CASADI_SYMBOL_EXPORT int {name}(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem) {{
  int status = {name}_steps({n}, 0, arg, res, iw, w, mem);
  return status == {LOOP_INPUT_NONFINITE} ? 0 : status;  /* here only the outputs count */
}}
CASADI_SYMBOL_EXPORT int {name}_checkout(void) {{ return {st}_checkout(); }}
CASADI_SYMBOL_EXPORT void {name}_release(int mem) {{ {st}_release(mem); }}
CASADI_SYMBOL_EXPORT void {name}_incref(void) {{ {st}_incref(); }}
CASADI_SYMBOL_EXPORT void {name}_decref(void) {{ {st}_decref(); }}
CASADI_SYMBOL_EXPORT casadi_int {name}_n_in(void) {{ return {n_in}; }}
CASADI_SYMBOL_EXPORT casadi_int {name}_n_out(void) {{ return {n_out}; }}
CASADI_SYMBOL_EXPORT const char* {name}_name_in(casadi_int i) {{
  switch (i) {{
{names_in}    default: return 0;
  }}
}}
CASADI_SYMBOL_EXPORT const char* {name}_name_out(casadi_int i) {{
  switch (i) {{
{names_out}    default: return 0;
  }}
}}
CASADI_SYMBOL_EXPORT const casadi_int* {name}_sparsity_in(casadi_int i) {{
  return i >= 0 && i < {n_in} ? {name}_sp_in[i] : 0;
}}
CASADI_SYMBOL_EXPORT const casadi_int* {name}_sparsity_out(casadi_int i) {{
  return i >= 0 && i < {n_out} ? {name}_sp_out[i] : 0;
}}
CASADI_SYMBOL_EXPORT int {name}_work(casadi_int *sz_arg, casadi_int* sz_res, casadi_int *sz_iw, casadi_int *sz_w) {{
  if ({st}_work(sz_arg, sz_res, sz_iw, sz_w)) return 1;
  if (sz_arg) *sz_arg = {n_in};
  if (sz_res) *sz_res = {n_out};
  return 0;
}}
"""


def _warn_once(kind: str, message: str) -> None:
    """One warning line per kind and process (``message`` holds no line break)."""
    if kind not in _warned:
        _warned.add(kind)
        warnings.warn(" ".join(message.split()), CompileWarning, stacklevel=3)


def _writable_dir(folder: Path) -> str | None:
    """``None`` if ``folder`` is (or can be made) a writable folder, else the reason it cannot."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        return "is not a folder"
    except OSError as err:
        return f"cannot be created ({err.strerror})"
    if not folder.is_dir():
        return "is not a folder"
    if not os.access(folder, os.W_OK | os.X_OK):
        return "is not writable"
    return None


_TEMP_CACHE_PREFIX = "pbsm-cache"


def _fallback_cache() -> Path | None:
    """A private temporary cache for this process (removed at exit), or ``None`` if none can be made.

    Its name carries this process's id (:func:`pbsm.atomic.temp_dir`), so the temporary caches of
    processes that were killed (no exit handler ran) are removed when the next one is made."""
    global _temp_cache
    if _temp_cache is None:
        base = Path(tempfile.gettempdir())
        atomic.remove_orphans(base, _TEMP_CACHE_PREFIX)
        try:
            _temp_cache = atomic.temp_dir(base, _TEMP_CACHE_PREFIX)
        except OSError:
            return None
        atexit.register(shutil.rmtree, _temp_cache, True)
    return _temp_cache


def _usable_cache() -> Path | None:
    """The cache folder to build in: :func:`cache_dir`, or a temporary one (with a warning), or ``None``."""
    raw = os.environ.get("PBSM_CACHE_DIR")
    if raw is not None and not raw.strip():
        reason, folder = "PBSM_CACHE_DIR is empty", None
    else:
        folder = cache_dir()
        why = _writable_dir(folder)
        reason = None if why is None else f"the build cache {folder} {why}"
    if reason is None:
        return folder
    temp = _fallback_cache()
    if temp is None:
        return None
    _warn_once("cache", f"{reason}: building in the temporary cache {temp} for this run")
    return temp


def _digest_file(path: Path) -> tuple[int, str]:
    h = hashlib.sha256()
    size = 0
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            size += len(block)
            h.update(block)
    return size, h.hexdigest()


def _stamp(lib: Path) -> Path:
    return lib.with_name(lib.name + ".sha256")


_STAMP_MAX_BYTES = 100  # "<size> <64 hex digits>\n": a stamp is about 80 bytes


def _read_stamp(path: Path) -> str | None:
    """The text of the stamp ``path`` if it is a regular file (not a link, a FIFO or a device) of at most
    :data:`_STAMP_MAX_BYTES`, else ``None`` (:func:`pbsm.atomic.read_small_file`: a stamp replaced by a
    FIFO or a link to ``/dev/zero`` neither hangs nor fills the memory)."""
    raw = atomic.read_small_file(path, _STAMP_MAX_BYTES)
    return None if raw is None else raw.decode("ascii", "replace")


def _verified(lib: Path) -> bool:
    """Whether ``lib`` is the library its stamp describes (size, SHA-256) and writable by its owner only."""
    try:
        st = lib.stat()
        size_text, digest = (_read_stamp(_stamp(lib)) or "").split()
        if not stat.S_ISREG(st.st_mode) or st.st_mode & 0o022 or st.st_size != int(size_text):
            return False
        return _digest_file(lib) == (int(size_text), digest)
    except (OSError, ValueError):
        return False


_WRITE_ERRORS = (errno.ENOSPC, errno.EDQUOT, errno.EROFS)  # a full disk or quota, a read-only mount
_DEFAULT_COMPILE_TIMEOUT_S = 600.0


def compile_timeout_s() -> float:
    """How long a build may take before the compiler is stopped and the functions run in the VM:
    ``$PBSM_COMPILE_TIMEOUT_S`` seconds, default 600 (the closed loop builds in seconds to a minute)."""
    raw = os.environ.get("PBSM_COMPILE_TIMEOUT_S", "")
    try:
        value = float(raw) if raw.strip() else _DEFAULT_COMPILE_TIMEOUT_S
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"PBSM_COMPILE_TIMEOUT_S {raw!r} is not allowed; it must be a positive number of seconds")
    return value


def _compiler(argv: list[str]) -> tuple[int, str]:
    """Run the compiler ``argv`` in a process group of its own: its exit status and stderr, or
    ``subprocess.TimeoutExpired`` after :func:`compile_timeout_s`, the whole group (cc1, as, ld) stopped."""
    timeout = compile_timeout_s()
    with subprocess.Popen(
        argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True
    ) as proc:
        try:
            _, stderr = proc.communicate(timeout=timeout)
        except BaseException:  # the timeout, or an interrupt: no compiler is left running
            with contextlib.suppress(OSError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            raise
    return proc.returncode, stderr


def _build(cmd: list[str], source: str, libname: str, lib: Path) -> str | None:
    """Build ``lib`` from ``source`` and stamp it; ``None`` on success, else the first line of the reason."""
    tmp = atomic.temp_dir(lib.parent, f".build-{libname}")
    try:
        src = tmp / f"{libname}.c"
        src.write_text(source)
        out = tmp / lib.name
        try:
            code, stderr = _compiler([*cmd, str(src), "-o", str(out), "-lm"])
        except OSError as err:
            return f"{cmd[0]} cannot be run ({err.strerror})"
        except subprocess.TimeoutExpired:
            return f"{cmd[0]} did not finish {libname} within {compile_timeout_s():g} s (PBSM_COMPILE_TIMEOUT_S)"
        if code != 0 or not out.is_file():
            first = next((ln for ln in stderr.splitlines() if ln.strip()), f"exit status {code}").strip()
            for errno_ in _WRITE_ERRORS:  # the compiler or linker could not write: the folder's fault, not the code's
                if os.strerror(errno_) in stderr:
                    raise OSError(errno_, os.strerror(errno_), str(lib.parent))
            return f"{cmd[0]} failed on {libname} ({first})"
        os.chmod(out, 0o755)  # never group- or world-writable, whatever the umask
        size, digest = _digest_file(out)
        os.replace(out, lib)  # atomic: a concurrent build of the same source is harmless
        # the stamp last (a kill leaves no stamp), replacing whatever has its name, a link included
        atomic.write_file(_stamp(lib), f"{size} {digest}\n", force=True, through_links=False)
        return None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _vm(functions: Sequence[ca.Function], loops: Mapping[str, tuple[ca.Function, int]], reason: str):
    _warn_once("vm", f"{reason}: running CasADi functions in the virtual machine")
    out = {fn.name(): fn for fn in functions}
    out.update({name: step.mapaccum(name, n, [0], [0]) for name, (step, n) in loops.items()})
    return out


def compile_functions(
    functions: Sequence[ca.Function],
    libname: str,
    loops: Mapping[str, tuple[ca.Function, int]] | None = None,
    cflags: Sequence[str] | None = None,
) -> dict[str, ca.Function]:
    """Compile ``functions`` into one cached shared library and load each with ``ca.external``.

    ``loops`` maps a name to ``(step, n)``: the library also holds that loop of ``n`` calls of
    ``step`` (:func:`loop_source`; ``step`` is compiled with it), loaded under that name (in the VM,
    ``step.mapaccum(name, n, [0], [0])``, the same function).  ``cflags`` are the compiler's flags
    (default :data:`CFLAGS`); they are part of the library's name, like its source.

    Returns the functions by name.  A library is loaded only if its size and SHA-256 match the
    stamp written when it was built and no one but its owner can write it; otherwise it is rebuilt.
    An unusable cache folder gives a temporary one; without a working C compiler the functions are
    returned as they are (VM).  Either case gives one :class:`CompileWarning` per process.
    """
    return _load(functions, libname, loops, cflags)[0]


def compile_loop(step: ca.Function, n: int, name: str, libname: str) -> tuple[ca.Function, LoopSteps | None]:
    """The loop ``name`` of ``n`` calls of ``step`` (:func:`compile_functions` with ``loops={name: (step,
    n)}``) and its entry for runs of any length (:class:`LoopSteps`; ``None`` in the VM)."""
    fns, lib = _load([], libname, {name: (step, n)})
    if lib is None:
        return fns[name], None
    try:
        return fns[name], LoopSteps(lib, fns[name])
    except OSError as err:  # loaded by CasADi but not by ctypes: the loop of n calls still runs
        _warn_once("steps", f"{lib} cannot be opened for runs of any length ({err}): running {name} by chunks")
        return fns[name], None


def build_library(source: str, libname: str, flags: Sequence[str] = ()) -> Path | None:
    """Build C ``source`` (self-contained) into a shared library in the build cache, as
    :func:`compile_functions` builds CasADi's (with :data:`CFLAGS` and ``flags``), and return its
    path; ``None`` with one :class:`CompileWarning` when it cannot be built (no compiler, no cache, a
    failed build).

    The library is named after the SHA-256 of the source and the command and stamped; a valid one is
    used where it is."""
    cc = c_compiler()
    if cc is None:
        _warn_once("library", f"no C compiler found: {libname} is not built")
        return None
    cmd = [cc, *CFLAGS, *flags]
    digest = hashlib.sha256((source + "\0" + " ".join(cmd)).encode()).hexdigest()[:20]
    name = f"{libname}-{digest}.so"
    raw = os.environ.get("PBSM_CACHE_DIR")
    home = cache_dir() / name if raw is None or raw.strip() else None
    if home is not None and _verified(home):
        return home
    for attempt in range(2):
        folder = _usable_cache() if attempt == 0 else _fallback_cache()
        if folder is None:
            break
        atomic.remove_orphans(folder)
        lib = folder / name
        try:
            failure = None if _verified(lib) else _build(cmd, source, libname, lib)
        except OSError as err:  # a cache that looked writable is not: once more in the temporary one
            if folder == _temp_cache:
                break
            _warn_once(
                "cache",
                f"the build cache {folder} cannot be written ({err.strerror or err}): building "
                f"in a temporary cache for this run",
            )
            continue
        if failure is not None:
            _warn_once("library", f"{failure}: {libname} is not built")
            return None
        return lib
    _warn_once("library", f"no build cache can be written: {libname} is not built")
    return None


def _load(functions, libname, loops, cflags: Sequence[str] | None = None) -> tuple[dict[str, ca.Function], Path | None]:
    """The functions by name (:func:`compile_functions`) and the library they were loaded from (None: VM)."""
    loops = dict(loops or {})
    cc = c_compiler()
    if cc is None:
        return _vm(functions, loops, "no C compiler found"), None
    steps = list({id(step): step for step, _ in loops.values() if all(step is not fn for fn in functions)}.values())
    source, _ = generate_source([*functions, *steps], libname)
    source += "".join(loop_source(step, n, name) for name, (step, n) in loops.items())
    cmd = [cc, *(CFLAGS if cflags is None else cflags)]
    digest = hashlib.sha256((source + "\0" + " ".join(cmd)).encode()).hexdigest()[:20]
    name = f"{libname}-{digest}.so"
    names = [*(fn.name() for fn in functions), *loops]
    raw = os.environ.get("PBSM_CACHE_DIR")
    home = cache_dir() / name if raw is None or raw.strip() else None
    if home is not None and _verified(home):  # a valid library is used where it is, a read-only cache's too
        fns, why = _external(names, home)
        if fns is not None:
            return fns, home
        return _in_temp(functions, loops, cmd, source, libname, name, f"{home} is stamped but cannot be loaded ({why})")
    folder = _usable_cache()
    if folder is None:
        return _vm(functions, loops, "no build cache can be created"), None
    atomic.remove_orphans(folder)
    lib = folder / name
    if not _verified(lib):
        try:
            failure = _build(cmd, source, libname, lib)
        except OSError as err:  # a cache that looked writable is not (read-only mount, full disk)
            if folder == _temp_cache:
                return _vm(
                    functions, loops, f"the temporary cache {folder} cannot be written ({err.strerror or err})"
                ), None
            why = f"the build cache {folder} cannot be written ({err.strerror or err})"
            return _in_temp(functions, loops, cmd, source, libname, name, why)
        if failure is not None:
            return _vm(functions, loops, failure), None
    fns, why = _external(names, lib)
    if fns is not None:
        return fns, lib
    if folder == _temp_cache:
        return _vm(functions, loops, f"{lib} cannot be loaded ({why})"), None
    return _in_temp(functions, loops, cmd, source, libname, name, f"{lib} cannot be loaded ({why})")


def _external(names: Sequence[str], lib: Path) -> tuple[dict[str, ca.Function] | None, str]:
    """The functions ``names`` of ``lib`` by ``ca.external``, or ``None`` and the first line of why not."""
    try:
        return {n: ca.external(n, str(lib)) for n in names}, ""
    except RuntimeError as err:
        return None, next((ln for ln in str(err).splitlines() if ln.strip()), "").strip()[:200]


def _in_temp(functions, loops, cmd, source, libname, name, reason) -> tuple[dict[str, ca.Function], Path | None]:
    """Build (or reuse) the library ``name`` in this process's temporary cache, because of ``reason``
    (one warning), and load it; the VM if that fails too."""
    temp = _fallback_cache()
    if temp is None:
        return _vm(functions, loops, f"{reason}; no temporary cache can be created"), None
    _warn_once("cache", f"{reason}: building in the temporary cache {temp} for this run")
    lib = temp / name
    try:
        failure = None if _verified(lib) else _build(cmd, source, libname, lib)
    except OSError as err:
        failure = f"the temporary cache {temp} cannot be written ({err.strerror or err})"
    if failure is not None:
        return _vm(functions, loops, failure), None
    fns, why = _external([*(fn.name() for fn in functions), *loops], lib)
    if fns is None:
        return _vm(functions, loops, f"{lib} cannot be loaded ({why})"), None
    return fns, lib


def step_count(name: str, n) -> int:
    """``n`` as the number of calls of a compiled loop ``name``: a positive whole number, else ValueError."""
    try:
        steps = operator.index(n)
    except TypeError:
        steps = 0
    if steps < 1:
        raise ValueError(f"{name}: {n!r} steps; it takes a positive whole number")
    return steps


def array_address(name: str, a, rows: int, width: int, what: str, writable: bool = False) -> int | None:
    """The address of ``a`` for the compiled loop ``name`` (``None`` for ``None``), once it is checked to be
    a C-contiguous float64 array of ``rows`` rows of ``width`` (a 1-D one of exactly that size; more rows
    may follow) and, if ``writable``, writable: the C code trusts the sizes, so a ValueError here names
    ``what`` instead."""
    if a is None:
        return None
    if not (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.flags.c_contiguous):
        raise ValueError(f"{name}: {what} must be a C-contiguous float64 array")
    if (a.size != rows * width) if a.ndim < 2 else (a.size < rows * width or a.shape[-1] != width):
        raise ValueError(f"{name}: {what} has shape {a.shape}; it needs {rows} rows of {width}")
    if writable and not a.flags.writeable:
        raise ValueError(f"{name}: {what} is read-only; the loop writes it")
    return a.ctypes.data


class LoopSteps:
    """A compiled loop (:func:`loop_source`) over a run of any length: ``{name}_steps``, called through ctypes.

    ``steps(n, args, res, held)`` runs ``n`` calls of the step in one call from Python: ``args`` and
    ``res`` are the loop's inputs and outputs as C-contiguous float64 arrays (or ``None``: zeros read,
    nothing written), a call's column a row (input 0, the initial state, one row; an input whose
    index is in ``held``, one row that every call reads; every other input and every output at least
    ``n`` rows).  Returns 0, :data:`LOOP_NONFINITE` if an output is not finite, or
    :data:`LOOP_INPUT_NONFINITE` if the outputs are but an input read row by row is not; a failed
    step raises.
    Sizes are checked before the call (the C code trusts them).  The call releases the GIL; each
    thread has its own work memory, so threads may run it side by side.
    """

    def __init__(self, lib: Path, fn: ca.Function):
        cdll = ctypes.CDLL(str(lib))  # the library ca.external loaded: the same code, already mapped
        self.name = fn.name()
        self._run = cdll[f"{self.name}_steps"]
        self._run.restype = ctypes.c_int
        self._run.argtypes = [ctypes.c_longlong, ctypes.c_longlong, *[ctypes.c_void_p] * 4, ctypes.c_int]
        self._checkout, self._release = cdll[f"{self.name}_checkout"], cdll[f"{self.name}_release"]
        self._checkout.restype, self._release.argtypes = ctypes.c_int, [ctypes.c_int]
        self.size_in = tuple(fn.size1_in(i) for i in range(fn.n_in()))
        self.size_out = tuple(fn.size1_out(i) for i in range(fn.n_out()))
        self._work = (fn.sz_iw(), fn.sz_w())
        self._local = threading.local()

    def __call__(self, n: int, args: Sequence, res: Sequence, held: Sequence[int] = ()) -> int:
        n = step_count(self.name, n)
        if len(args) != len(self.size_in) or len(res) != len(self.size_out):
            raise ValueError(f"{self.name} takes {len(self.size_in)} inputs and {len(self.size_out)} outputs")
        held_bits = 0
        for i in held:
            if not 1 <= i < len(self.size_in):
                raise ValueError(f"{self.name}: held input {i}; only inputs 1 to {len(self.size_in) - 1} can be")
            held_bits |= 1 << i
        inputs = [
            array_address(self.name, a, 1 if i == 0 or i in held else n, self.size_in[i], f"input {i}")
            for i, a in enumerate(args)
        ]
        outputs = [array_address(self.name, a, n, self.size_out[i], f"output {i}", True) for i, a in enumerate(res)]
        work = self._local.__dict__.get("work")
        if work is None:
            work = self._local.work = (np.zeros(self._work[0] + 1, dtype=np.int64), np.zeros(self._work[1] + 1))
        # a long run in slices of LOOP_SLICE_STEPS calls, each slice starting from the state the one
        # before it wrote: the same calls in the same order (the same results to the bit), and Python
        # gets to a Ctrl-C between slices instead of after the whole run; a run whose states are not
        # written (output 0 not given) runs in one piece
        piece = LOOP_SLICE_STEPS if outputs[0] is not None else n
        status = 0
        for start in range(0, n, piece):
            m = min(piece, n - start)
            arg = (ctypes.c_void_p * len(inputs))(
                *(
                    self._offset(p, i, start, self.size_in[i], outputs[0], held) if p is not None or i == 0 else None
                    for i, p in enumerate(inputs)
                )
            )
            out = (ctypes.c_void_p * len(outputs))(
                *(None if p is None else p + 8 * start * self.size_out[i] for i, p in enumerate(outputs))
            )
            mem = self._checkout()
            try:
                got = self._run(m, held_bits, arg, out, work[0].ctypes.data, work[1].ctypes.data, mem)
            finally:
                self._release(mem)
            if got not in (0, LOOP_NONFINITE, LOOP_INPUT_NONFINITE):
                raise RuntimeError(f"evaluating {self.name} failed (status {got})")
            status = got if status == 0 or got == LOOP_NONFINITE else status
        return status

    def _offset(self, pointer, i: int, start: int, width: int, states, held) -> int | None:
        """Where input ``i`` of the slice starting at call ``start`` begins: the initial state, or for a
        later slice the state written by the call before it; a held input as given; any other at its row."""
        if i == 0:
            return pointer if start == 0 else states + 8 * (start - 1) * self.size_out[0]
        return pointer if i in held else pointer + 8 * start * width


class BufferedCall:
    """Evaluate a CasADi function on preallocated NumPy arrays through its buffer interface.

    A plain call converts every argument to a ``DM`` and every result back, which for a chunk of a
    closed loop costs more than the computation.  Here the inputs are copied into fixed
    column-major arrays (a single column is repeated across a wider input) and the function writes
    its results in place; ``None`` for an input keeps what the previous call copied there.  The
    returned arrays are overwritten by the next call.
    """

    def __init__(self, fn: ca.Function):
        self.fn = fn
        self._ins = [np.zeros(fn.size_in(i), order="F") for i in range(fn.n_in())]
        self._outs = [np.zeros(fn.size_out(i), order="F") for i in range(fn.n_out())]
        for i in range(fn.n_in()):
            if fn.nnz_in(i) != fn.numel_in(i):
                raise ValueError(f"input {fn.name_in(i)} of {fn.name()} is sparse; BufferedCall needs dense inputs")
        self._buf, self._eval = fn.buffer()
        for i, arr in enumerate(self._ins):
            self._buf.set_arg(i, memoryview(arr.reshape(-1, order="F")))
        for i, arr in enumerate(self._outs):
            self._buf.set_res(i, memoryview(arr.reshape(-1, order="F")))

    def __call__(self, *args) -> list[np.ndarray]:
        if len(args) != len(self._ins):
            raise ValueError(f"{self.fn.name()} takes {len(self._ins)} inputs, got {len(args)}")
        for dst, src in zip(self._ins, args, strict=True):
            if src is None:
                continue
            src = np.asarray(src, dtype=float)
            dst[...] = src.reshape(dst.shape[0], -1) if src.size != dst.size or src.ndim != 2 else src
        self._eval()
        return self._outs
