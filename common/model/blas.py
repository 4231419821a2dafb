"""numpy's own OpenBLAS, declared for numba kernels: the BLAS and LAPACK routines behind dot and solve.

numpy's wheel ships OpenBLAS (ILP64, symbols prefixed `scipy_` and suffixed `64_`). A kernel that calls
the routine numpy would call, with numpy's arguments, gets numpy's bits (docs/performance.md, "The
compiled IK"). The library is the file numpy itself loaded; LLVM resolves the symbols by name, so the
kernels stay in numba's cache.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import llvmlite.binding as llvm
import numpy as np
from numba import types

_LIBS = Path(np.__file__).resolve().parent.parent / "numpy.libs"
_SYMBOLS = ("scipy_cblas_dsyrk64_", "scipy_cblas_dgemv64_", "scipy_dgesv_64_")


def _library() -> str:
    for path in sorted(_LIBS.glob("libscipy_openblas64_*.so")):
        lib = ctypes.CDLL(str(path))
        if all(hasattr(lib, s) for s in _SYMBOLS):
            return str(path)
    raise ImportError(
        f"upaa's IK calls the OpenBLAS bundled with numpy's wheel (PyPI); none with {', '.join(_SYMBOLS)} "
        f"is in {_LIBS}: install numpy from PyPI (pip install numpy)"
    )


llvm.load_library_permanently(_library())

# CBLAS enums (cblas.h)
ROW_MAJOR, COL_MAJOR = 101, 102
NO_TRANS = 111
UPPER = 121

_I32, _I64, _F64, _PTR = types.int32, types.int64, types.float64, types.voidptr
# C = alpha A A^T + beta C (one triangle): order, uplo, trans, n, k, alpha, A, lda, beta, C, ldc
dsyrk = types.ExternalFunction(
    _SYMBOLS[0], types.void(_I32, _I32, _I32, _I64, _I64, _F64, _PTR, _I64, _F64, _PTR, _I64)
)
# y = alpha A x + beta y: order, trans, m, n, alpha, A, lda, x, incx, beta, y, incy
dgemv = types.ExternalFunction(
    _SYMBOLS[1], types.void(_I32, _I32, _I64, _I64, _F64, _PTR, _I64, _PTR, _I64, _F64, _PTR, _I64)
)
# LAPACK's A X = B by LU (Fortran: every argument a pointer): n, nrhs, A, lda, ipiv, B, ldb, info
dgesv = types.ExternalFunction(_SYMBOLS[2], types.void(*[_PTR] * 8))
