"""A CasADi SX step run on several runs at once: each operation on a vector of lanes (AVX).

:func:`lane_source` writes C for ``step`` in which every instruction of its algorithm acts on a
``__m256d``, four doubles, one per run: the runs of a batch advance together, each operation one
vector instruction for the four (trigonometric and other ``math.h`` calls lane by lane).  Every lane
does the operations the scalar code CasADi generates does, in the same order and on the same values,
so a lane's results are those of the scalar step bit for bit (``x > y ? x : y`` is ``max_pd`` to
the bit, NaNs and signed zeros included, ``x > 0 ? x : -x`` is ``max(x, -x)``, a comparison is 1.0
or 0.0, ``c ? x : 0`` a mask).  Multiplications and additions stay apart (no fused multiply-add),
as in the scalar build.

The loop around it (the exported function ``name``) is :func:`pbsm.compile.loop_source`'s loop for
four runs at a time: the state kept in vectors from call to call, the inputs gathered lane by lane (a row shared by
the four runs, such as a batch's reference, read once), every lane's outputs written to its own
arrays, and each lane's status (finite outputs, finite inputs) returned.  :class:`LaneSteps` calls
it.  It is built where the compiler targets AVX2 (:func:`pbsm.compile.host_flags`); elsewhere a batch
runs the scalar loop.  On the 2-core development machine four runs of the closed loop in lanes took
0.42x the time of the four runs one after the other (half of what is left is the 48 sincos calls a
period, lane by lane: a vector sincos would not be glibc's to the bit).
"""

from __future__ import annotations

import ctypes
from collections.abc import Sequence
from pathlib import Path

import casadi as ca
import numpy as np

from pbsm import compile

__all__ = ["LANES", "FLAGS", "available", "supported", "lane_source", "LaneSteps", "compile_lanes"]

LANES = 4
"""Runs per vector: four doubles in an AVX register."""

_BINARY = {
    ca.OP_ADD: "_mm256_add_pd({0}, {1})",
    ca.OP_SUB: "_mm256_sub_pd({0}, {1})",
    ca.OP_MUL: "_mm256_mul_pd({0}, {1})",
    ca.OP_DIV: "_mm256_div_pd({0}, {1})",
    ca.OP_FMAX: "_mm256_max_pd({0}, {1})",  # x > y ? x : y, lane by lane
    ca.OP_FMIN: "_mm256_min_pd({0}, {1})",  # x < y ? x : y
    ca.OP_LT: "V_BOOL(_mm256_cmp_pd({0}, {1}, _CMP_LT_OQ))",
    ca.OP_LE: "V_BOOL(_mm256_cmp_pd({0}, {1}, _CMP_LE_OQ))",
    ca.OP_EQ: "V_BOOL(_mm256_cmp_pd({0}, {1}, _CMP_EQ_OQ))",
    ca.OP_NE: "V_BOOL(_mm256_cmp_pd({0}, {1}, _CMP_NEQ_UQ))",
    ca.OP_AND: "V_BOOL(_mm256_and_pd(V_TRUE({0}), V_TRUE({1})))",
    ca.OP_OR: "V_BOOL(_mm256_or_pd(V_TRUE({0}), V_TRUE({1})))",
    ca.OP_IF_ELSE_ZERO: "_mm256_and_pd(V_TRUE({0}), {1})",  # c ? x : 0 (+0 when false)
}
_UNARY = {
    ca.OP_NEG: "_mm256_xor_pd({0}, V_SIGN)",
    ca.OP_SQ: "_mm256_mul_pd({0}, {0})",
    ca.OP_TWICE: "_mm256_add_pd({0}, {0})",  # 2.*x, exactly
    ca.OP_SQRT: "_mm256_sqrt_pd({0})",
    ca.OP_FABS: "_mm256_max_pd({0}, _mm256_xor_pd({0}, V_SIGN))",  # x > 0 ? x : -x, -0 for +0 included
    ca.OP_FLOOR: "_mm256_floor_pd({0})",
    ca.OP_CEIL: "_mm256_ceil_pd({0})",
    ca.OP_NOT: "V_BOOL(_mm256_cmp_pd({0}, V_ZERO, _CMP_EQ_OQ))",
    ca.OP_SIGN: "v_sign({0})",
}
# math.h functions, called lane by lane (the scalar code's calls; sin and cos of one value in one sincos)
_CALL1 = {
    ca.OP_SIN: "sin",
    ca.OP_COS: "cos",
    ca.OP_TAN: "tan",
    ca.OP_ASIN: "asin",
    ca.OP_ACOS: "acos",
    ca.OP_ATAN: "atan",
    ca.OP_EXP: "exp",
    ca.OP_LOG: "log",
    ca.OP_SINH: "sinh",
    ca.OP_COSH: "cosh",
    ca.OP_TANH: "tanh",
    ca.OP_ERF: "erf",
}
_CALL2 = {ca.OP_POW: "pow", ca.OP_ATAN2: "atan2", ca.OP_FMOD: "fmod", ca.OP_COPYSIGN: "copysign"}
_STRUCTURAL = {ca.OP_INPUT, ca.OP_OUTPUT, ca.OP_CONST}


def supported(step: ca.Function) -> str | None:
    """``None`` if :func:`lane_source` can write ``step``, else why not (one line)."""
    if not step.is_a("SXFunction"):
        return f"{step.name()} is not an SX function"
    known = {*_BINARY, *_UNARY, *_CALL1, *_CALL2, *_STRUCTURAL}
    names = {getattr(ca, n): n for n in dir(ca) if n.startswith("OP_")}
    for k in range(step.n_instructions()):
        op = step.instruction_id(k)
        if op not in known:
            return f"{step.name()} has an operation the lanes do not write ({names.get(op, op)})"
    for i in range(step.n_in()):
        if step.nnz_in(i) != step.numel_in(i) or step.size2_in(i) != 1:
            return f"input {step.name_in(i)} of {step.name()} is not a dense column"
    for i in range(step.n_out()):
        if step.nnz_out(i) != step.numel_out(i) or step.size2_out(i) != 1:
            return f"output {step.name_out(i)} of {step.name()} is not a dense column"
    if step.size1_out(0) != step.size1_in(0):
        return f"{step.name()}: its first output has {step.size1_out(0)} rows, its first input {step.size1_in(0)}"
    return None


def _constant(value: float) -> str:
    if np.isnan(value):
        return "V_SPLAT(NAN)"
    if np.isinf(value):
        return "V_SPLAT(INFINITY)" if value > 0 else "V_SPLAT(-INFINITY)"
    return f"V_SPLAT({float(value)!r})"


def _body(step: ca.Function) -> list[str]:
    """The statements of one lane call of ``step``: inputs ``in{i}[j]``, outputs ``out{i}[j]`` (vectors)."""
    n = step.n_instructions()
    ops = [step.instruction_id(k) for k in range(n)]
    ins = [step.instruction_input(k) for k in range(n)]
    outs = [step.instruction_output(k) for k in range(n)]
    current: dict[int, str] = {}  # work entry -> the variable that holds its value now
    args_of: list[tuple] = []
    for k in range(n):
        op = ops[k]
        if op in (ca.OP_INPUT, ca.OP_CONST):
            args_of.append(())
        else:
            arity = 1 if op in _UNARY or op in _CALL1 or op == ca.OP_OUTPUT else 2
            args_of.append(tuple(current[w] for w in ins[k][:arity]))
        if op != ca.OP_OUTPUT:
            current[outs[k][0]] = f"v{k}"
    # sin and cos of one value: one sincos per lane, where the first of the two was
    first: dict[tuple, int] = {}
    for k in range(n):
        if ops[k] in (ca.OP_SIN, ca.OP_COS):
            first.setdefault((ops[k], args_of[k][0]), k)
    pair_of: dict[int, tuple[int, int]] = {}  # instruction -> (its sin, its cos)
    for (op, arg), k in first.items():
        if op == ca.OP_SIN and (ca.OP_COS, arg) in first:
            c = first[(ca.OP_COS, arg)]
            pair_of[k] = pair_of[c] = (k, c)
    lines = []
    for k in range(n):
        op, a = ops[k], args_of[k]
        if op == ca.OP_INPUT:
            lines.append(f"const __m256d v{k} = in{ins[k][0]}[{ins[k][1]}];")
        elif op == ca.OP_CONST:
            lines.append(f"const __m256d v{k} = {_constant(step.instruction_constant(k))};")
        elif op == ca.OP_OUTPUT:
            lines.append(f"out{outs[k][0]}[{outs[k][1]}] = {a[0]};")
        elif k in pair_of:
            s, c = pair_of[k]
            if k == min(s, c):
                lines.append(f"__m256d v{s}, v{c};")
                lines.append(f"v_sincos({a[0]}, &v{s}, &v{c});")
        elif op in _BINARY:
            lines.append(f"const __m256d v{k} = {_BINARY[op].format(*a)};")
        elif op in _UNARY:
            lines.append(f"const __m256d v{k} = {_UNARY[op].format(*a)};")
        elif op in _CALL1:
            lines.append(f"const __m256d v{k} = V_CALL1({_CALL1[op]}, {a[0]});")
        elif op in _CALL2:
            lines.append(f"const __m256d v{k} = V_CALL2({_CALL2[op]}, {a[0]}, {a[1]});")
        else:  # supported() refuses it first
            raise ValueError(f"{step.name()}: operation {op} has no lane form")
    return lines


_PRELUDE = r"""
#include <math.h>
#include <fenv.h>
#include <immintrin.h>
#define V_SPLAT(c) _mm256_set1_pd(c)
#define V_ZERO _mm256_setzero_pd()
#define V_SIGN _mm256_set1_pd(-0.0)
#define V_ONE _mm256_set1_pd(1.0)
#define V_BOOL(mask) _mm256_and_pd(mask, V_ONE)
#define V_TRUE(x) _mm256_cmp_pd(x, V_ZERO, _CMP_NEQ_UQ)
#define V_CALL1(f, x) v_call1(f, x)
#define V_CALL2(f, x, y) v_call2(f, x, y)
static inline __m256d v_call1(double (*f)(double), __m256d x) {
  double a[4] __attribute__((aligned(32)));
  _mm256_store_pd(a, x);
  return _mm256_set_pd(f(a[3]), f(a[2]), f(a[1]), f(a[0]));
}
static inline __m256d v_call2(double (*f)(double, double), __m256d x, __m256d y) {
  double a[4] __attribute__((aligned(32))), b[4] __attribute__((aligned(32)));
  _mm256_store_pd(a, x);
  _mm256_store_pd(b, y);
  return _mm256_set_pd(f(a[3], b[3]), f(a[2], b[2]), f(a[1], b[1]), f(a[0], b[0]));
}
static inline void v_sincos(__m256d x, __m256d* s, __m256d* c) {
  double a[4] __attribute__((aligned(32))), sa[4] __attribute__((aligned(32))), ca[4] __attribute__((aligned(32)));
  int l;
  _mm256_store_pd(a, x);
  for (l = 0; l < 4; l++) {
    sa[l] = sin(a[l]);
    ca[l] = cos(a[l]);
  }
  *s = _mm256_load_pd(sa);
  *c = _mm256_load_pd(ca);
}
static inline __m256d v_sign(__m256d x) {  /* x < 0 ? -1 : x > 0 ? 1 : x */
  __m256d neg = _mm256_cmp_pd(x, V_ZERO, _CMP_LT_OQ), pos = _mm256_cmp_pd(V_ZERO, x, _CMP_LT_OQ);
  __m256d r = _mm256_blendv_pd(x, V_ONE, pos);
  return _mm256_blendv_pd(r, _mm256_set1_pd(-1.0), neg);
}
"""


def lane_source(step: ca.Function, name: str) -> str:
    """C source of ``name``, ``step`` on :data:`LANES` runs at a time (see the module's docstring).

    ``{name}(n, held, arg, res, status)``: ``arg[i * LANES + l]`` is input ``i`` of lane ``l`` (``n``
    columns, or one if bit ``i`` of ``held`` is set; input 0, the initial state, one; NULL reads
    zeros), ``res[i * LANES + l]`` output ``i`` of lane ``l`` (``n`` columns; NULL: not written), and
    ``status[l]`` is set to lane ``l``'s status (0, :data:`pbsm.compile.LOOP_NONFINITE` or
    :data:`pbsm.compile.LOOP_INPUT_NONFINITE`, as :func:`pbsm.compile.loop_source`'s loop).
    """
    why = supported(step)
    if why is not None:
        raise ValueError(why)
    n_in, n_out = step.n_in(), step.n_out()
    size_in = [step.size1_in(i) for i in range(n_in)]
    size_out = [step.size1_out(i) for i in range(n_out)]
    nx, L = size_in[0], LANES
    body = "\n".join("  " + line for line in _body(step))
    params_in = ", ".join(f"const __m256d* in{i}" for i in range(n_in))
    params_out = ", ".join(f"__m256d* out{i}" for i in range(n_out))
    ints = lambda v: ", ".join(map(str, v))  # noqa: E731
    max_out = max(size_out)
    call_in = ", ".join(["x", *(f"vin + {sum(size_in[1:i])}" for i in range(1, n_in))])
    call_out = ", ".join(["xn", *(f"vout + {sum(size_out[1:i])}" for i in range(1, n_out))])
    n_vin, n_vout = max(1, sum(size_in[1:])), max(1, sum(size_out[1:]))
    out_offset = [0] + [sum(size_out[1:i]) for i in range(1, n_out)]
    scan = 0 if compile.nonfinite_constants_stay_inside(step) else 1
    return f"""/* {name}: {step.name()} on {L} runs at a time, one lane each (pbsm.lanes.lane_source) */
{_PRELUDE}
static inline void {name}_lane({params_in}, {params_out}) {{
{body}
}}
{compile.finite_source(name, "double", "long long")}
static __m256d {name}_gather(const double* const* p, long long offset, long long j, int shared) {{
  if (shared) return p[0] ? _mm256_set1_pd(p[0][offset + j]) : V_ZERO;
  return _mm256_set_pd(p[3] ? p[3][offset + j] : 0, p[2] ? p[2][offset + j] : 0,
                       p[1] ? p[1][offset + j] : 0, p[0] ? p[0][offset + j] : 0);
}}
#if defined(_WIN32)
#define {name}_EXPORT __declspec(dllexport)
#else
#define {name}_EXPORT __attribute__((visibility("default")))
#endif
{name}_EXPORT int {name}(long long n, long long held, const double** arg, double** res, int* status) {{
  static const long long size_in[{n_in}] = {{{ints(size_in)}}}, size_out[{n_out}] = {{{ints(size_out)}}};
  static const long long out_offset[{n_out}] = {{{ints(out_offset)}}};
  static const int scan = {scan};  /* 1: a non-finite constant of the step may reach an output unflagged */
  __m256d x[{nx}], xn[{nx}], vin[{n_vin}], vout[{n_vout}], acc = V_ZERO;
  double lanes_out[{max_out}][{L}] __attribute__((aligned(32)));
  long long k, i, j, stride[{n_in}], base;
  int l, shared[{n_in}], once[{L}], flagged;
  fexcept_t saved;
  fegetexceptflag(&saved, FE_ALL_EXCEPT);
  for (i = 0; i < {n_in}; i++) {{
    stride[i] = i > 0 && held >> i & 1 ? 0 : size_in[i];
    shared[i] = 1;
    for (l = 1; l < {L}; l++) shared[i] &= arg[i * {L} + l] == arg[i * {L}];
  }}
  for (l = 0; l < {L}; l++) {{
    once[l] = 1;
    for (i = 0; i < {n_in}; i++)
      if ((i == 0 || !stride[i]) && arg[i * {L} + l]) once[l] &= {name}_finite(arg[i * {L} + l], size_in[i]);
  }}
  for (j = 0; j < {nx}; j++) x[j] = {name}_gather(arg, 0, j, 0);
  base = 0;
  for (i = 1; i < {n_in}; i++) {{  /* the held inputs, read once */
    if (!stride[i])
      for (j = 0; j < size_in[i]; j++) vin[base + j] = {name}_gather(arg + i * {L}, 0, j, shared[i]);
    base += size_in[i];
  }}
  feclearexcept(FE_ALL_EXCEPT);
  for (k = 0; k < n; k++) {{
    base = 0;
    for (i = 1; i < {n_in}; i++) {{
      if (stride[i])
        for (j = 0; j < size_in[i]; j++) {{
          __m256d v = {name}_gather(arg + i * {L}, k * stride[i], j, shared[i]);
          vin[base + j] = v;
          acc = _mm256_add_pd(acc, _mm256_sub_pd(v, v));
        }}
      base += size_in[i];
    }}
    {name}_lane({call_in}, {call_out});
    for (i = 0; i < {n_out}; i++) {{
      const __m256d* o = i == 0 ? xn : vout + out_offset[i];
      int any = 0;
      for (l = 0; l < {L}; l++) any |= res[i * {L} + l] != 0;
      if (!any) continue;
      for (j = 0; j < size_out[i]; j++) _mm256_store_pd(lanes_out[j], o[j]);
      for (l = 0; l < {L}; l++) {{
        double* r = res[i * {L} + l];
        if (r)
          for (j = 0; j < size_out[i]; j++) r[k * size_out[i] + j] = lanes_out[j][l];
      }}
    }}
    for (j = 0; j < {nx}; j++) x[j] = xn[j];
  }}
  flagged = fetestexcept(FE_OVERFLOW | FE_DIVBYZERO | FE_INVALID);
  {{
    double a[4] __attribute__((aligned(32)));
    _mm256_store_pd(a, acc);
    for (l = 0; l < {L}; l++) {{
      int per_call = a[l] == 0;
      status[l] = 0;
      if (scan || flagged || !once[l] || !per_call) {{
        for (i = 0; i < {n_out} && status[l] == 0; i++)
          if (res[i * {L} + l] && !{name}_finite(res[i * {L} + l], n * size_out[i]))
            status[l] = {compile.LOOP_NONFINITE};
        if (status[l] == 0 && !per_call) status[l] = {compile.LOOP_INPUT_NONFINITE};
      }}
    }}
  }}
  fesetexceptflag(&saved, FE_ALL_EXCEPT);
  return 0;
}}
"""


FLAGS = ("-fschedule-insns", "-fsched-pressure")
"""Added to :data:`pbsm.compile.CFLAGS` for the lanes' library: GCC's scheduling before register
allocation (off by default on x86), which orders the instructions only, so the results are the same
bit for bit; four runs of the 10 s circle took 0.946x the time without it, twice (medians of 20
alternating rounds on the 2-core machine).  The single-run step gained nothing measurable from it
(0.97-0.99x, within the machine's noise), so its build is left as it is."""


def available() -> bool:
    """Whether this build runs lanes: the compiler targets AVX (:func:`pbsm.compile.host_flags`)."""
    return "-mavx2" in compile.CFLAGS


def compile_lanes(step: ca.Function, name: str, libname: str) -> LaneSteps | None:
    """``step`` on :data:`LANES` runs at a time (:func:`lane_source`), built in the cache
    (:func:`pbsm.compile.build_library`) and loaded; ``None`` where lanes are not available (no AVX,
    an operation they do not write, no compiler: then a batch runs the single-run loop)."""
    if not available() or supported(step) is not None:
        return None
    lib = compile.build_library(lane_source(step, name), libname, FLAGS)
    if lib is None:
        return None
    try:
        return LaneSteps(lib, name, step)
    except OSError as err:
        compile._warn_once("library", f"{lib} cannot be loaded ({err}): batches run one run at a time")
        return None


class LaneSteps:
    """The lanes' loop (:func:`lane_source`) of a library, called through ctypes.

    ``steps(n, args, res, held)`` runs ``n`` calls of the step on up to :data:`LANES` runs at once:
    ``args[i]`` is input ``i`` (C-contiguous float64, a call's column a row, as
    :class:`pbsm.compile.LoopSteps` takes it), either one array that every run reads or a list of one
    array per run; ``res[i]`` a list of one array (or ``None``) per run.  The number of runs is the
    length of ``res[0]``, 1 to :data:`LANES`.  Returns each run's status (0,
    :data:`pbsm.compile.LOOP_NONFINITE` or :data:`pbsm.compile.LOOP_INPUT_NONFINITE`).  Runs of more
    than :data:`pbsm.compile.LOOP_SLICE_STEPS` calls go in slices, so that Python sees a Ctrl-C
    between them; the call releases the GIL, so threads may run blocks side by side.
    """

    def __init__(self, lib: Path, name: str, step: ca.Function):
        self.name, self.lib = name, lib
        self._run = ctypes.CDLL(str(lib))[name]
        self._run.restype = ctypes.c_int
        self._run.argtypes = [ctypes.c_longlong, ctypes.c_longlong, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
        self.size_in = tuple(step.size1_in(i) for i in range(step.n_in()))
        self.size_out = tuple(step.size1_out(i) for i in range(step.n_out()))

    def __call__(self, n: int, args: Sequence, res: Sequence, held: Sequence[int] = ()) -> list[int]:
        steps = compile.step_count(self.name, n)
        if len(args) != len(self.size_in) or len(res) != len(self.size_out):
            raise ValueError(f"{self.name} takes {len(self.size_in)} inputs and {len(self.size_out)} outputs")
        runs = len(res[0])
        if not 1 <= runs <= LANES or any(r is not None and len(r) != runs for r in res):
            raise ValueError(f"{self.name}: every output needs one array (or None) per run, for 1 to {LANES} runs")
        for i in held:
            if not 1 <= i < len(self.size_in):
                raise ValueError(f"{self.name}: held input {i}; only inputs 1 to {len(self.size_in) - 1} can be")
        held_bits = sum(1 << i for i in set(held))
        inputs = []  # per input, per lane (a padding lane reads lane 0's)
        for i, a in enumerate(args):
            per_run = list(a) if isinstance(a, list | tuple) else [a] * runs
            if len(per_run) != runs:
                raise ValueError(f"{self.name}: input {i} has {len(per_run)} arrays for {runs} runs")
            rows = 1 if i == 0 or i in held else steps
            ptrs = [compile.array_address(self.name, x, rows, self.size_in[i], f"input {i}") for x in per_run]
            inputs.append(ptrs + [ptrs[0]] * (LANES - runs))
        outputs = []
        for i, r in enumerate(res):
            per_run = list(r) if r is not None else [None] * runs
            ptrs = [compile.array_address(self.name, x, steps, self.size_out[i], f"output {i}", True) for x in per_run]
            outputs.append(ptrs + [None] * (LANES - runs))
        status = [0] * runs
        # a long run in slices, each lane's slice starting from the state its slice before wrote (a
        # padding lane follows lane 0); a lane whose states are not written makes the run one piece
        states = outputs[0][:runs] + [outputs[0][0]] * (LANES - runs)
        piece = compile.LOOP_SLICE_STEPS if all(p is not None for p in states) else steps
        for start in range(0, steps, piece):
            m = min(piece, steps - start)
            arg = (ctypes.c_void_p * (len(inputs) * LANES))()
            for i, ptrs in enumerate(inputs):
                for lane, p in enumerate(ptrs):
                    if i == 0 and start > 0:
                        p = states[lane] + 8 * (start - 1) * self.size_out[0]
                    elif p is not None and i != 0 and i not in held:
                        p += 8 * start * self.size_in[i]
                    arg[i * LANES + lane] = p
            out = (ctypes.c_void_p * (len(outputs) * LANES))()
            for i, ptrs in enumerate(outputs):
                for lane, p in enumerate(ptrs):
                    out[i * LANES + lane] = None if p is None else p + 8 * start * self.size_out[i]
            got = (ctypes.c_int * LANES)()
            self._run(m, held_bits, arg, out, got)
            for lane in range(runs):
                if status[lane] == 0 or got[lane] == compile.LOOP_NONFINITE:
                    status[lane] = got[lane] or status[lane]
        return status
