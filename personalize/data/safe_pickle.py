"""A safe reader of the word pickles in PATS ``text/meta`` tables: it never unpickles.

PATS stores each interval's words as a pandas table whose word column is a pickle of a numpy
object array. ``pickle.loads`` on such bytes would run whatever the file names, so a crafted
``.h5`` file could execute code. :func:`decode_word_pickle` instead walks the opcodes with
:func:`pickletools.genops` and interprets a tiny subset itself: strings, numbers, tuples,
lists, the memo, and the handful of globals numpy uses to rebuild an object array
(``_reconstruct``, ``ndarray``, ``dtype``, ``_codecs.encode``). Those globals are never
imported or called: each maps to a marker the interpreter handles. Anything else (another
global, opcode or element type) is refused with a :class:`~personalize.errors.DataError`.

Used by :func:`personalize.data.pats.read_word_timings`; kept apart so that the security
boundary is one small module that can be read and reviewed on its own.
"""

from __future__ import annotations

import math
import pickletools
from dataclasses import dataclass
from typing import Any

import numpy as np

from personalize.errors import DataError

MAX_WORD_PICKLE_BYTES = 64 * 1024 * 1024
"""Largest word pickle :func:`decode_word_pickle` accepts, in bytes."""

__all__ = ["MAX_WORD_PICKLE_BYTES", "decode_word_pickle"]

# The only globals the word decoder recognizes. They are never imported: each name maps to a
# marker that the decoder interprets itself.
_RECONSTRUCT = "ndarray._reconstruct"
_NDARRAY = "numpy.ndarray"
_DTYPE = "numpy.dtype"
_ENCODE = "_codecs.encode"
_ALLOWED_GLOBALS = {
    ("numpy.core.multiarray", "_reconstruct"): _RECONSTRUCT,
    ("numpy._core.multiarray", "_reconstruct"): _RECONSTRUCT,
    ("numpy", "ndarray"): _NDARRAY,
    ("numpy", "dtype"): _DTYPE,
    ("_codecs", "encode"): _ENCODE,
}


@dataclass
class _Global:
    name: str


@dataclass
class _Array:
    state: Any = None


@dataclass
class _Dtype:
    kind: str
    state: Any = None


class _Mark:
    pass


_MARK = _Mark()
_SCALAR_OPS = {
    "NONE": lambda a: None,
    "NEWTRUE": lambda a: True,
    "NEWFALSE": lambda a: False,
}
_ARG_OPS = {  # opcodes that push their decoded argument
    "INT", "BININT", "BININT1", "BININT2", "LONG", "LONG1", "LONG4", "FLOAT", "BINFLOAT",
    "STRING", "BINSTRING", "SHORT_BINSTRING", "BINBYTES", "SHORT_BINBYTES", "BINBYTES8",
    "UNICODE", "BINUNICODE", "SHORT_BINUNICODE", "BINUNICODE8",
}  # fmt: skip


def _refuse(what: str) -> DataError:
    return DataError(
        f"the word pickle {what}, which the safe decoder refuses (it accepts only an array "
        "of strings); the file may be crafted: do not load it with pickle"
    )


def _reduce(func: Any, args: Any) -> Any:
    if not isinstance(func, _Global) or not isinstance(args, tuple):
        raise _refuse("calls something other than an allowed constructor")
    if func.name == _RECONSTRUCT:
        if len(args) != 3 or not (isinstance(args[0], _Global) and args[0].name == _NDARRAY):
            raise _refuse("reconstructs something other than a numpy array")
        return _Array()
    if func.name == _DTYPE:
        if not args or args[0] not in ("O", "O8", "O4"):
            raise _refuse(f"builds the dtype {args[0] if args else None!r}, not an object dtype")
        return _Dtype(kind=args[0])
    if func.name == _ENCODE:
        if len(args) == 2 and isinstance(args[0], str) and args[1] in ("latin1", "latin-1"):
            return args[0].encode("latin1")
        raise _refuse("encodes something other than a latin1 string")
    raise _refuse(f"calls {func.name}")


def decode_word_pickle(data: bytes) -> np.ndarray:
    """Decode a pandas word column pickle without unpickling it.

    Walks the opcodes with :func:`pickletools.genops` and interprets a tiny subset itself:
    strings, numbers, tuples, lists, the memo, and the three globals numpy uses to rebuild an
    object array (``_reconstruct``, ``ndarray``, ``dtype``), none of which is imported or called.
    Any other global, opcode or element type is refused.

    Args:
        data: the pickle bytes (one row of ``text/meta/block*_values``).

    Returns:
        the words as an object array of str, of the pickled shape (1-D or 2-D).

    Raises:
        DataError: the bytes are not a pickle of an array/list of strings.
    """
    if len(data) > MAX_WORD_PICKLE_BYTES:
        raise _refuse(f"is {len(data)} bytes long")
    stack: list[Any] = []
    memo: dict[int, Any] = {}
    result: Any = None
    try:
        for op, arg, _pos in pickletools.genops(data):
            name = op.name
            if name in ("PROTO", "FRAME"):
                continue
            if name in _ARG_OPS:
                stack.append(arg)
            elif name in _SCALAR_OPS:
                stack.append(_SCALAR_OPS[name](arg))
            elif name == "MARK":
                stack.append(_MARK)
            elif name == "MEMOIZE":
                memo[len(memo)] = stack[-1]
            elif name in ("PUT", "BINPUT", "LONG_BINPUT"):
                memo[int(arg)] = stack[-1]
            elif name in ("GET", "BINGET", "LONG_BINGET"):
                stack.append(memo[int(arg)])
            elif name in ("EMPTY_TUPLE", "EMPTY_LIST"):
                stack.append(() if name == "EMPTY_TUPLE" else [])
            elif name in ("TUPLE1", "TUPLE2", "TUPLE3"):
                n = int(name[-1])
                items = tuple(stack[-n:])
                del stack[-n:]
                stack.append(items)
            elif name in ("TUPLE", "LIST", "APPENDS"):
                k = max(i for i, v in enumerate(stack) if v is _MARK)
                items = stack[k + 1 :]
                del stack[k:]
                if name == "APPENDS":
                    if not isinstance(stack[-1], list):
                        raise _refuse("appends to something other than a list")
                    stack[-1].extend(items)
                else:
                    stack.append(tuple(items) if name == "TUPLE" else list(items))
            elif name == "APPEND":
                item = stack.pop()
                if not isinstance(stack[-1], list):
                    raise _refuse("appends to something other than a list")
                stack[-1].append(item)
            elif name in ("GLOBAL", "STACK_GLOBAL"):
                if name == "GLOBAL":
                    module, _, attr = str(arg).partition(" ")
                else:
                    attr, module = stack.pop(), stack.pop()
                key = (module, attr)
                if key not in _ALLOWED_GLOBALS:
                    raise _refuse(f"names the global {module}.{attr}")
                stack.append(_Global(_ALLOWED_GLOBALS[key]))
            elif name == "REDUCE":
                args = stack.pop()
                stack.append(_reduce(stack.pop(), args))
            elif name == "BUILD":
                state = stack.pop()
                if not isinstance(stack[-1], (_Array, _Dtype)):
                    raise _refuse("sets the state of something other than an array")
                stack[-1].state = state
            elif name == "STOP":
                result = stack.pop()
                break
            else:
                raise _refuse(f"uses the opcode {name}")
    except DataError:
        raise
    except (ValueError, IndexError, KeyError, TypeError) as err:
        raise DataError(f"the word pickle is malformed ({err})") from None
    return _words_from(result)


def _words_from(obj: Any) -> np.ndarray:
    if isinstance(obj, list) and all(isinstance(w, str) for w in obj):
        out = np.empty(len(obj), dtype=object)
        out[:] = obj
        return out
    if not isinstance(obj, _Array) or not isinstance(obj.state, tuple) or len(obj.state) != 5:
        raise _refuse(f"holds a {type(obj).__name__}, not an array or list of strings")
    _version, shape, dtype, fortran, values = obj.state
    if not isinstance(dtype, _Dtype) or not isinstance(values, list):
        raise _refuse("holds an array that is not an object array of strings")
    if not all(isinstance(w, str) for w in values):
        kinds = sorted({type(w).__name__ for w in values if not isinstance(w, str)})
        raise _refuse(f"holds array elements of type {', '.join(kinds)}")
    if not isinstance(shape, tuple) or not all(isinstance(n, int) for n in shape):
        raise _refuse(f"holds an array of shape {shape!r}")
    if math.prod(shape) != len(values) or len(shape) > 2:
        raise _refuse(f"holds {len(values)} values for the shape {shape}")
    out = np.empty(len(values), dtype=object)
    out[:] = values
    return out.reshape(shape, order="F" if fortran else "C")
