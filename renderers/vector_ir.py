"""LLVM IR pieces shared by the renderers' 4-wide numba intrinsics (``@intrinsic`` codegen).

Used by ``scatter._add_scaled_light`` and ``scatter._add_core_span`` (Alg. 2's band and core sums), ``raytrace.kernel._bilinear_rgb`` and
``raytrace.exact``'s row products. They emit plain IEEE operations without fast-math flags, so
an intrinsic built from them rounds each lane exactly as the scalar code it replaces.
"""
from __future__ import annotations

from llvmlite import ir

#: Four float64 lanes (RGBA sums, weight plus RGB) and four float32 lanes (one RGBA texel).
DOUBLE4 = ir.VectorType(ir.DoubleType(), 4)
FLOAT4 = ir.VectorType(ir.FloatType(), 4)
_LANE = ir.IntType(32)
_ROW = ir.Constant(ir.IntType(64), 4)


def splat(builder: ir.IRBuilder, value: ir.Value, vector: ir.VectorType = DOUBLE4) -> ir.Value:
    """``value`` in every one of the 4 lanes of ``vector`` (insert, then broadcast shuffle)."""
    single = builder.insert_element(ir.Constant(vector, ir.Undefined), value, ir.Constant(_LANE, 0))
    return builder.shuffle_vector(single, ir.Constant(vector, ir.Undefined),
                                  ir.Constant(ir.VectorType(_LANE, 4), [0, 0, 0, 0]))


def element_pointer(builder: ir.IRBuilder, data: ir.Value, index: ir.Value, vector: ir.VectorType) -> ir.Value:
    """Elements ``index`` .. ``index + 3`` of a contiguous array at ``data`` as a pointer to one 4-lane ``vector``."""
    return builder.bitcast(builder.gep(data, [index]), vector.as_pointer())


def row_pointer(builder: ir.IRBuilder, data: ir.Value, index: ir.Value, vector: ir.VectorType) -> ir.Value:
    """Row ``index`` (int64) of a C-contiguous (N, 4) array at ``data`` as a pointer to one 4-lane ``vector``."""
    return element_pointer(builder, data, builder.mul(index, _ROW), vector)


def widened_texel(builder: ir.IRBuilder, data: ir.Value, index: ir.Value) -> ir.Value:
    """Row ``index`` of a C-contiguous (N, 4) float32 array (one RGBA texel: one 16-byte load) as DOUBLE4."""
    return builder.fpext(builder.load(row_pointer(builder, data, index, FLOAT4), align=4), DOUBLE4)
