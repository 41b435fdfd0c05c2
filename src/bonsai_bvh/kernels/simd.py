"""A small vector layer for Numba kernels: 4 and 8 lanes of float32 and int32 in LLVM vector registers.

Numba does not vectorise fixed 4- or 8-wide loops (its LLVM pipeline runs without the SLP
vectoriser, numba PR #8852), so the box tests of a wide BVH node compile to scalar code. Here a
Numba type is held in an LLVM ``<N x float>`` / ``<N x i32>`` value (``register_model``), and every
operation is an ``@intrinsic`` that emits generic LLVM IR: vector loads and stores, ``fadd``,
``fcmp`` + ``select``, ``bitcast`` of an ``<N x i1>`` compare to an integer bit mask and back (``vselect``), ``llvm.cttz``,
``llvm.ctpop``, ``llvm.fabs``, ``llvm.masked.compressstore``, ``llvm.prefetch``. LLVM lowers them for whatever CPU
Numba targets: SSE to AVX-512 on x86-64 (one ``vcmpleps`` into a ``k`` mask, ``tzcnt`` to walk its
bits), NEON on arm64 (an 8-lane op becomes two 4-lane ones). Nothing here is target-specific;
:func:`native_lanes` tells Python code which width fills a register, and the kernels work at
either width. The values survive loops, ``prange`` and ``cache=True``.

Semantics (tested against numpy in ``tests/test_simd.py``):

* ``vmax(a, b)`` is ``a if a > b else b`` lane by lane and ``vmin(a, b)`` is ``a if a < b else b``:
  a NaN in ``a`` yields ``b`` (x86's ``maxps(b, a)``). The slab test relies on it: the NaN that
  ``0 * inf`` gives for a ray lying in a box's face plane is ignored, as in the scalar test.
* Compares are ordered (false when either side is NaN) and return an ``int64`` bit mask, bit ``k``
  for lane ``k``.
* Loads and stores take any C-contiguous array with 4-byte elements and a flat element index; the
  int loads reinterpret the bits (a float32 record array may hold int32 fields). ``load_splat*``
  loads one element into every lane.
* Stores are volatile, so that each is one plain vector store: LLVM 22 would otherwise turn
  "grow the bin by this box" (``store8f(b, k, vmax(load8f(b, k), row))``) into a masked store,
  ``vmaskmovps`` on AVX2, slow on AMD and never forwarded to the next load (``_store_exact``).
"""

from __future__ import annotations

import llvmlite.binding as llvm_binding
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic, models, register_model


class Vec(types.Type):
    """A vector of ``lanes`` float32 (``kind == "f"``) or int32 (``kind == "i"``) values."""

    def __init__(self, kind: str, lanes: int):
        self.kind = kind
        self.lanes = lanes
        super().__init__(name=f"vec{lanes}{kind}")


vec4f, vec8f, vec4i, vec8i = Vec("f", 4), Vec("f", 8), Vec("i", 4), Vec("i", 8)


def _llvm_elem(kind):
    return ir.FloatType() if kind == "f" else ir.IntType(32)


def _llvm_vec(vt: Vec):
    return ir.VectorType(_llvm_elem(vt.kind), vt.lanes)


@register_model(Vec)
class _VecModel(models.PrimitiveModel):
    def __init__(self, dmm, fe_type):
        super().__init__(dmm, fe_type, _llvm_vec(fe_type))


def native_lanes() -> int:
    """float32 lanes of this CPU's widest vector register as Numba targets it: 8 with AVX (or
    wider), 4 otherwise (SSE, NEON)."""
    feats = llvm_binding.get_host_cpu_features()
    return 8 if feats.get("avx", False) else 4


def _is_array4(a) -> bool:
    return isinstance(a, types.Array) and a.layout == "C" and a.dtype.bitwidth == 32


def _elem_pointer(context, builder, arrty, arr, idx, idxty, elem):
    a = context.make_array(arrty)(context, builder, arr)
    base = builder.bitcast(a.data, ir.PointerType(elem))
    i = context.cast(builder, idx, idxty, types.intp)
    return builder.gep(base, [i])


def _make_load(vt: Vec):
    @intrinsic
    def load(typingctx, arr, idx):
        if not (_is_array4(arr) and isinstance(idx, types.Integer)):
            return None

        def codegen(context, builder, sig, args):
            lv = _llvm_vec(vt)
            p = _elem_pointer(context, builder, sig.args[0], args[0], args[1], sig.args[1], _llvm_elem(vt.kind))
            return builder.load(builder.bitcast(p, ir.PointerType(lv)), align=4)

        return vt(arr, idx), codegen

    return load


def _broadcast(builder, vt: Vec, x):
    """``x`` (an LLVM scalar of ``vt``'s element type) in every lane of a ``vt`` vector."""
    lv = _llvm_vec(vt)
    v = builder.insert_element(ir.Constant(lv, ir.Undefined), x, ir.Constant(ir.IntType(32), 0))
    zeros = ir.Constant(ir.VectorType(ir.IntType(32), vt.lanes), [0] * vt.lanes)
    return builder.shuffle_vector(v, ir.Constant(lv, ir.Undefined), zeros)


def _make_load_splat(vt: Vec):
    @intrinsic
    def load_splat(typingctx, arr, idx):
        """``arr.flat[idx]`` in every lane: one scalar load and a broadcast (``vbroadcastss`` from
        memory with AVX), with no index checks or negative-index wraparound, as ``load*``."""
        if not (_is_array4(arr) and isinstance(idx, types.Integer)):
            return None

        def codegen(context, builder, sig, args):
            p = _elem_pointer(context, builder, sig.args[0], args[0], args[1], sig.args[1], _llvm_elem(vt.kind))
            return _broadcast(builder, vt, builder.load(p, align=4))

        return vt(arr, idx), codegen

    return load_splat


class _VolatileStore(ir.instructions.StoreInstr):
    """``store volatile``: llvmlite's builder writes no volatile stores."""

    def descr(self, buf):
        val, ptr = self.operands
        buf.append(f"store volatile {val.type} {val.get_reference()}, {ptr.type} {ptr.get_reference()}, "
                   f"align {self.align}{self._stringify_metadata(leading_comma=True)}\n")


def _store_exact(builder, val, ptr):
    """Store ``val`` at ``ptr`` as one plain vector store, never as a masked one.

    LLVM 22's DAG combiner folds ``store(select(m, x, load p), p)`` into a masked store
    (``foldToMaskedStore``, llvm-project PR #145176), which is every "grow the bin by this box"
    (``store(vmax(load p, row), p)``) and every lane-wise update through ``vselect``. On AVX2 that
    is ``vmaskmovps``: microcoded on AMD Zen 1-3 and never forwarded to the next load of the same
    bin (llvm-project issue #213195; the fix, PR #214187, is newer than Numba's LLVM). A volatile
    store is exempt from the fold and otherwise the same instruction (what it bought: CHANGELOG).
    """
    st = _VolatileStore(builder.block, val, ptr)
    st.align = 4
    builder._insert(st)


def _make_store(vt: Vec):
    @intrinsic
    def store(typingctx, arr, idx, v):
        if not (_is_array4(arr) and isinstance(idx, types.Integer) and v == vt):
            return None

        def codegen(context, builder, sig, args):
            lv = _llvm_vec(vt)
            p = _elem_pointer(context, builder, sig.args[0], args[0], args[1], sig.args[1], _llvm_elem(vt.kind))
            _store_exact(builder, args[2], builder.bitcast(p, ir.PointerType(lv)))
            return context.get_dummy_value()

        return types.void(arr, idx, v), codegen

    return store


def _make_splat(vt: Vec):
    scalar = types.float32 if vt.kind == "f" else types.int32

    @intrinsic
    def splat(typingctx, x):
        if not isinstance(x, (types.Float, types.Integer, types.Boolean)):
            return None

        def codegen(context, builder, sig, args):
            return _broadcast(builder, vt, context.cast(builder, args[0], sig.args[0], scalar))

        return vt(x), codegen

    return splat


@intrinsic
def splat_as(typingctx, v, x):
    """A vector of ``v``'s type (lanes and kind) with ``x`` in every lane: constants for code
    written once for 4 and 8 lanes."""
    if not (isinstance(v, Vec) and isinstance(x, (types.Float, types.Integer, types.Boolean))):
        return None
    scalar = types.float32 if v.kind == "f" else types.int32

    def codegen(context, builder, sig, args):
        return _broadcast(builder, v, context.cast(builder, args[1], sig.args[1], scalar))

    return v(v, x), codegen


def _make_binary(op: str):
    @intrinsic
    def binary(typingctx, a, b):
        if not (isinstance(a, Vec) and a == b):
            return None
        vt = a

        def codegen(context, builder, sig, args):
            x, y = args
            if vt.kind == "f":
                return {"add": builder.fadd, "sub": builder.fsub, "mul": builder.fmul, "div": builder.fdiv}[op](x, y)
            if op == "div":
                return builder.sdiv(x, y)
            return {"add": builder.add, "sub": builder.sub, "mul": builder.mul}[op](x, y)

        return vt(a, b), codegen

    return binary


def _make_minmax(greater: bool):
    @intrinsic
    def minmax(typingctx, a, b):
        if not (isinstance(a, Vec) and a == b):
            return None
        vt = a

        def codegen(context, builder, sig, args):
            x, y = args
            if vt.kind == "f":
                c = builder.fcmp_ordered(">" if greater else "<", x, y)
            else:
                c = builder.icmp_signed(">" if greater else "<", x, y)
            return builder.select(c, x, y)

        return vt(a, b), codegen

    return minmax


_FCMP = {"lt": "<", "le": "<=", "gt": ">", "ge": ">=", "eq": "==", "ne": "!="}


def _cmp_vector(builder, vt, op, x, y):
    if vt.kind == "f":
        if op == "ne":
            return builder.fcmp_unordered("!=", x, y)
        return builder.fcmp_ordered(_FCMP[op], x, y)
    return builder.icmp_signed(_FCMP[op], x, y)


def _make_compare(op: str):
    @intrinsic
    def compare(typingctx, a, b):
        if not (isinstance(a, Vec) and a == b):
            return None
        vt = a

        def codegen(context, builder, sig, args):
            c = _cmp_vector(builder, vt, op, *args)
            bits = builder.bitcast(c, ir.IntType(vt.lanes))
            return builder.zext(bits, ir.IntType(64))

        return types.int64(a, b), codegen

    return compare


def _make_select(op: str):
    @intrinsic
    def select(typingctx, a, b, x, y):
        if not (isinstance(a, Vec) and a == b and isinstance(x, Vec) and x == y and x.lanes == a.lanes):
            return None

        def codegen(context, builder, sig, args):
            c = _cmp_vector(builder, a, op, args[0], args[1])
            return builder.select(c, args[2], args[3])

        return x(a, b, x, y), codegen

    return select


@intrinsic
def vselect(typingctx, mask, x, y):
    """``x`` in the lanes whose bit is set in the integer bit ``mask`` (as the compares return it,
    bit ``k`` for lane ``k``), ``y`` elsewhere. Masks combine with ``&``, ``|`` and ``~`` as integers;
    LLVM folds a compare's mask straight back into a vector select (a ``k`` register with
    AVX-512, a blend elsewhere)."""
    if not (isinstance(mask, types.Integer) and isinstance(x, Vec) and x == y):
        return None
    vt = x

    def codegen(context, builder, sig, args):
        m64 = context.cast(builder, args[0], sig.args[0], types.int64)
        bits = builder.trunc(m64, ir.IntType(vt.lanes))
        m = builder.bitcast(bits, ir.VectorType(ir.IntType(1), vt.lanes))
        return builder.select(m, args[1], args[2])

    return x(mask, x, y), codegen


@intrinsic
def vconcat(typingctx, lo, hi):
    """The 8-lane vector of the lanes of ``lo`` then those of ``hi`` (two 4-lane vectors of one
    kind): one ``shufflevector``."""
    if not (isinstance(lo, Vec) and lo == hi and lo.lanes == 4):
        return None
    out = Vec(lo.kind, 8)

    def codegen(context, builder, sig, args):
        idx = ir.Constant(ir.VectorType(ir.IntType(32), 8), list(range(8)))
        return builder.shuffle_vector(args[0], args[1], idx)

    return out(lo, hi), codegen


def _make_bitcast(kind: str):
    @intrinsic
    def bitcast(typingctx, v):
        if not (isinstance(v, Vec) and v.kind != kind):
            return None
        out = Vec(kind, v.lanes)

        def codegen(context, builder, sig, args):
            return builder.bitcast(args[0], _llvm_vec(out))

        return out(v), codegen

    return bitcast


as_ints = _make_bitcast("i")
as_ints.__doc__ = """The int32 vector of the same bits as the float32 vector ``v`` (a ``bitcast``: no instruction)."""
as_floats = _make_bitcast("f")
as_floats.__doc__ = """The float32 vector of the same bits as the int32 vector ``v`` (a ``bitcast``: no instruction)."""


@intrinsic
def vabs(typingctx, a):
    """``|a|`` lane by lane (``llvm.fabs``; float vectors)."""
    if not (isinstance(a, Vec) and a.kind == "f"):
        return None

    def codegen(context, builder, sig, args):
        lv = _llvm_vec(a)
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(lv, [lv]), f"llvm.fabs.v{a.lanes}f32")
        return builder.call(fn, [args[0]])

    return a(a), codegen


@intrinsic
def vget(typingctx, v, i):
    """Lane ``i`` of ``v`` as a scalar (float32 or int32)."""
    if not (isinstance(v, Vec) and isinstance(i, types.Integer)):
        return None
    scalar = types.float32 if v.kind == "f" else types.int32

    def codegen(context, builder, sig, args):
        k = context.cast(builder, args[1], sig.args[1], types.int32)
        return builder.extract_element(args[0], k)

    return scalar(v, i), codegen


@intrinsic
def vset(typingctx, v, i, x):
    """``v`` with lane ``i`` replaced by ``x``."""
    if not (isinstance(v, Vec) and isinstance(i, types.Integer) and isinstance(x, (types.Float, types.Integer))):
        return None
    scalar = types.float32 if v.kind == "f" else types.int32

    def codegen(context, builder, sig, args):
        k = context.cast(builder, args[1], sig.args[1], types.int32)
        s = context.cast(builder, args[2], sig.args[2], scalar)
        return builder.insert_element(args[0], s, k)

    return v(v, i, x), codegen


@intrinsic
def row_half_area(typingctx, v):
    """Half surface area of the box row ``v = (-lx, -ly, -lz, ., ux, uy, uz, .)`` (a ``vec8f``, the
    32-byte reference rows of ``builders/sweep.py``): ``dx dy + dy dz + dz dx`` with ``d = u + (-l)``,
    summed in that order, as the scalar code does."""
    if v != vec8f:
        return None

    def codegen(context, builder, sig, args):
        x = args[0]
        lane = [builder.extract_element(x, ir.Constant(ir.IntType(32), k)) for k in range(8)]
        dx = builder.fadd(lane[4], lane[0])
        dy = builder.fadd(lane[5], lane[1])
        dz = builder.fadd(lane[6], lane[2])
        return builder.fadd(builder.fadd(builder.fmul(dx, dy), builder.fmul(dy, dz)), builder.fmul(dz, dx))

    return types.float32(v), codegen


@intrinsic
def ctz(typingctx, m):
    """Index of the lowest set bit of the non-zero mask ``m`` (``llvm.cttz``: ``tzcnt`` on x86)."""
    if not isinstance(m, types.Integer):
        return None

    def codegen(context, builder, sig, args):
        x = context.cast(builder, args[0], sig.args[0], types.int64)
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.IntType(64), [ir.IntType(64), ir.IntType(1)]),
                                            "llvm.cttz.i64")
        return builder.call(fn, [x, ir.Constant(ir.IntType(1), 1)])

    return types.int64(m), codegen


@intrinsic
def popcount(typingctx, m):
    """Number of set bits of the mask ``m`` (``llvm.ctpop``)."""
    if not isinstance(m, types.Integer):
        return None

    def codegen(context, builder, sig, args):
        x = context.cast(builder, args[0], sig.args[0], types.int64)
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.IntType(64), [ir.IntType(64)]),
                                            "llvm.ctpop.i64")
        return builder.call(fn, [x])

    return types.int64(m), codegen


@intrinsic
def prefetch(typingctx, arr, idx):
    """Ask for the cache line that holds ``arr.flat[idx]`` (``llvm.prefetch``: read, keep in all
    cache levels; ``prefetcht0`` on x86-64, ``prfm pldl1keep`` on arm64). Changes no result."""
    if not (_is_array4(arr) and isinstance(idx, types.Integer)):
        return None

    def codegen(context, builder, sig, args):
        p = _elem_pointer(context, builder, sig.args[0], args[0], args[1], sig.args[1], ir.FloatType())
        i8p = ir.IntType(8).as_pointer()
        i32 = ir.IntType(32)
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.VoidType(), [i8p, i32, i32, i32]),
                                            "llvm.prefetch.p0i8")
        builder.call(fn, [builder.bitcast(p, i8p), ir.Constant(i32, 0), ir.Constant(i32, 3), ir.Constant(i32, 1)])
        return context.get_dummy_value()

    return types.none(arr, idx), codegen


def _make_compress(vt: Vec):
    @intrinsic
    def compress(typingctx, arr, idx, v, mask):
        """Store the lanes of ``v`` whose bit is set in ``mask`` contiguously at ``arr.flat[idx:]``
        (``llvm.masked.compressstore``: ``vcompressps`` with AVX-512, a scalar sequence elsewhere);
        returns how many were stored."""
        if not (_is_array4(arr) and isinstance(idx, types.Integer) and v == vt and isinstance(mask, types.Integer)):
            return None

        def codegen(context, builder, sig, args):
            elem = _llvm_elem(vt.kind)
            lv = _llvm_vec(vt)
            p = _elem_pointer(context, builder, sig.args[0], args[0], args[1], sig.args[1], elem)
            m64 = context.cast(builder, args[3], sig.args[3], types.int64)
            bits = builder.trunc(m64, ir.IntType(vt.lanes))
            mvec = builder.bitcast(bits, ir.VectorType(ir.IntType(1), vt.lanes))
            suffix = f"v{vt.lanes}{'f32' if vt.kind == 'f' else 'i32'}"
            fnty = ir.FunctionType(ir.VoidType(), [lv, ir.PointerType(elem), ir.VectorType(ir.IntType(1), vt.lanes)])
            fn = cgutils.get_or_insert_function(builder.module, fnty, f"llvm.masked.compressstore.{suffix}")
            builder.call(fn, [args[2], p, mvec])
            cfn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.IntType(64), [ir.IntType(64)]),
                                                 "llvm.ctpop.i64")
            return builder.call(cfn, [builder.zext(bits, ir.IntType(64))])

        return types.int64(arr, idx, v, mask), codegen

    return compress


load4f, load8f, load4i, load8i = (_make_load(t) for t in (vec4f, vec8f, vec4i, vec8i))
load_splat4f, load_splat8f, load_splat4i, load_splat8i = (_make_load_splat(t) for t in (vec4f, vec8f, vec4i, vec8i))
store4f, store8f, store4i, store8i = (_make_store(t) for t in (vec4f, vec8f, vec4i, vec8i))
splat4f, splat8f, splat4i, splat8i = (_make_splat(t) for t in (vec4f, vec8f, vec4i, vec8i))
compress4f, compress8f, compress4i, compress8i = (_make_compress(t) for t in (vec4f, vec8f, vec4i, vec8i))
vadd, vsub, vmul, vdiv = (_make_binary(op) for op in ("add", "sub", "mul", "div"))
vmax, vmin = _make_minmax(True), _make_minmax(False)
lt_mask, le_mask, gt_mask, ge_mask, eq_mask, ne_mask = (_make_compare(op) for op in ("lt", "le", "gt", "ge", "eq", "ne"))
select_lt, select_le, select_gt, select_ge, select_eq = (_make_select(op) for op in ("lt", "le", "gt", "ge", "eq"))

__all__ = ["Vec", "vec4f", "vec8f", "vec4i", "vec8i", "native_lanes",
           "load4f", "load8f", "load4i", "load8i", "load_splat4f", "load_splat8f", "load_splat4i", "load_splat8i",
           "store4f", "store8f", "store4i", "store8i",
           "splat4f", "splat8f", "splat4i", "splat8i", "compress4f", "compress8f", "compress4i", "compress8i",
           "splat_as", "vadd", "vsub", "vmul", "vdiv", "vmax", "vmin", "vabs", "vget", "vset",
           "lt_mask", "le_mask", "gt_mask", "ge_mask", "eq_mask", "ne_mask",
           "select_lt", "select_le", "select_gt", "select_ge", "select_eq", "vselect", "vconcat", "ctz", "popcount", "row_half_area", "prefetch"]
