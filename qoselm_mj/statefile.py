"""A file format for state trees that cannot run code when read (no pickle).

A state tree is what `agent.get_state()` returns: nested dicts with string keys and lists,
whose leaves are numpy arrays of numeric dtype (bool, int, uint, float, complex), Python
ints (any size: a generator's 128-bit state), floats, bools, strings and None.

It is stored as one ``.npz`` file (a zip of ``.npy`` files, read with
``allow_pickle=False``): every array is one member, ``a0.npy``, ``a1.npy``, ...; the member
``tree.npy`` holds a UTF-8 JSON document with the structure, the scalars and references
``{"$array": "a0"}`` to the arrays.  Reading checks everything before any array is
allocated: only numeric ``.npy`` members, sizes under a limit, every reference resolved
and every member referenced once.  Arrays come back with their dtype, shape and memory
order, scalars with their type and value (NaN as a NaN), so ``load(save(t)) == t`` bit for
bit.
"""

from __future__ import annotations

import io
import json
import math
import zipfile
from pathlib import Path

import numpy as np

from .errors import QoselmError

FORMAT = "qoselm-mj-state"
VERSION = 1
TREE_MEMBER = "tree"
ARRAY_KEY = "$array"
NUMERIC_KINDS = "biufc"
MAX_DEPTH = 64
MAX_TREE_BYTES = 64 * 2**20
MAX_ARRAY_BYTES = 8 * 2**30  # all arrays of one file together
MAX_MEMBERS = 4096  # a state file has tens of arrays, an episode file 14
# A member may expand to at most MAX_RATIO times the archive's compressed bytes (beyond
# MAX_PLAIN_BYTES): checkpoints are stored uncompressed (ratio 1), trajectories compress
# about 3.5x; a zip bomb (8 MB that inflate to 8 GB) is refused from the zip directory,
# before a byte of it is decompressed.
MAX_RATIO = 200
MAX_PLAIN_BYTES = 64 * 2**20


class StateFileError(QoselmError, ValueError):
    """A state tree cannot be written or a state file cannot be read (one line)."""


# ------------------------------------------------------------------------------ writing

def _encode(node, arrays: dict, where: str, depth: int):
    if depth > MAX_DEPTH:
        raise StateFileError(f"{where}: nested more than {MAX_DEPTH} levels deep")
    if node is None or isinstance(node, (bool, str)):
        return node
    if isinstance(node, int):  # not bool (handled above)
        return int(node)
    if isinstance(node, float):  # also numpy.float64, a float subclass: stored as a float
        return float(node)
    if isinstance(node, np.ndarray):
        if node.dtype.kind not in NUMERIC_KINDS or node.dtype.fields is not None \
                or node.dtype.subdtype is not None:
            raise StateFileError(f"{where}: arrays must be numeric, got dtype {node.dtype}")
        name = f"a{len(arrays)}"
        arrays[name] = node
        return {ARRAY_KEY: name}
    if isinstance(node, dict):
        out = {}
        for k, v in node.items():
            if not isinstance(k, str):
                raise StateFileError(f"{where}: keys must be strings, got {k!r}")
            if k == ARRAY_KEY:
                raise StateFileError(f"{where}: the key {ARRAY_KEY!r} is reserved")
            out[k] = _encode(v, arrays, f"{where}.{k}", depth + 1)
        return out
    if isinstance(node, list):
        return [_encode(v, arrays, f"{where}[{i}]", depth + 1) for i, v in enumerate(node)]
    raise StateFileError(f"{where}: cannot store a {type(node).__module__}."
                         f"{type(node).__qualname__} (only arrays, numbers, strings, None, "
                         f"dicts and lists)")


def encode(tree) -> bytes:
    """The .npz bytes of a state tree (StateFileError for anything but a plain tree)."""
    arrays: dict = {}
    doc = {"format": FORMAT, "version": VERSION, "tree": _encode(tree, arrays, "state", 0)}
    text = json.dumps(doc, allow_nan=True, separators=(",", ":")).encode("utf-8")
    buf = io.BytesIO()
    np.savez(buf, **{TREE_MEMBER: np.frombuffer(text, np.uint8)}, **arrays)
    return buf.getvalue()


def save(path, tree) -> None:
    """Write a state tree to `path` atomically (temporary file, fsync, rename)."""
    from .fileio import write_bytes

    write_bytes(path, encode(tree), suffix=".npz")


# ------------------------------------------------------------------------------ reading

def _members(zf: zipfile.ZipFile, where: str, kinds: str = NUMERIC_KINDS,
             max_bytes: int = MAX_ARRAY_BYTES) -> dict:
    """{name without .npy: ZipInfo}, after checking each member's .npy header."""
    out = {}
    total = 0
    infos = zf.infolist()
    if len(infos) > MAX_MEMBERS:
        raise StateFileError(f"{where}: {len(infos)} members, more than the {MAX_MEMBERS} a "
                             f"state or trajectory file has")
    declared = sum(i.file_size for i in infos)
    packed = sum(i.compress_size for i in infos)
    if declared > max_bytes + 2**20 * len(infos) or \
            declared > max(MAX_PLAIN_BYTES, MAX_RATIO * packed):
        raise StateFileError(f"{where}: its members expand to {declared / 1e6:.0f} MB from "
                             f"{packed / 1e6:.1f} MB (a zip bomb?); not read")
    for info in infos:
        name = info.filename
        if not name.endswith(".npy") or "/" in name or name[:-4] in out:
            raise StateFileError(f"{where}: unexpected member {name!r}")
        with zf.open(info) as f:
            try:
                version = np.lib.format.read_magic(f)
                if version == (1, 0):
                    shape, _, dtype = np.lib.format.read_array_header_1_0(f)
                elif version == (2, 0):
                    shape, _, dtype = np.lib.format.read_array_header_2_0(f)
                else:
                    raise ValueError(f"unsupported .npy version {version}")
            except ValueError as e:
                raise StateFileError(f"{where}: member {name}: {' '.join(str(e).split())}") \
                    from None
        if any(d < 0 for d in shape):
            raise StateFileError(f"{where}: member {name} has a negative shape {shape}")
        if dtype.hasobject or dtype.kind not in kinds or dtype.fields is not None:
            raise StateFileError(f"{where}: member {name} has dtype {dtype}; only numeric "
                                 f"arrays are read")
        size = int(np.prod(shape, dtype=object)) * dtype.itemsize
        if size > info.file_size:
            raise StateFileError(f"{where}: member {name} claims {size} bytes of data but "
                                 f"holds {info.file_size}")
        total += size
        if total > max_bytes:
            raise StateFileError(f"{where}: arrays larger than {max_bytes >> 20} MiB")
        out[name[:-4]] = info
    return out


def _read(zf, info, where):
    with zf.open(info) as f:
        try:
            return np.lib.format.read_array(f, allow_pickle=False)
        except (ValueError, OSError, EOFError, zipfile.BadZipFile) as e:
            raise StateFileError(f"{where}: member {info.filename} is damaged: "
                                 f"{' '.join(str(e).split())}") from None


def _decode(node, arrays: dict, used: set, where: str, depth: int):
    if depth > MAX_DEPTH:
        raise StateFileError(f"{where}: nested more than {MAX_DEPTH} levels deep")
    if node is None or isinstance(node, (bool, int, float, str)):
        return node
    if isinstance(node, dict):
        if ARRAY_KEY in node:
            name = node[ARRAY_KEY]
            if len(node) != 1 or not isinstance(name, str) or name not in arrays \
                    or name == TREE_MEMBER:
                raise StateFileError(f"{where}: bad array reference {node!r}"[:200])
            if name in used:
                raise StateFileError(f"{where}: array {name} referenced twice")
            used.add(name)
            return arrays[name]
        return {k: _decode(v, arrays, used, f"{where}.{k}", depth + 1) for k, v in node.items()}
    if isinstance(node, list):
        return [_decode(v, arrays, used, f"{where}[{i}]", depth + 1) for i, v in enumerate(node)]
    raise StateFileError(f"{where}: unexpected value {node!r}"[:200])


def decode(data, where: str = "state file"):
    """The state tree from .npz bytes (or a file path); StateFileError (one line) for
    anything else."""
    try:
        zf = zipfile.ZipFile(io.BytesIO(data) if isinstance(data, bytes) else data)
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as e:
        raise StateFileError(f"{where}: not a state file (not a readable .npz: "
                             f"{' '.join(str(e).split())})") from None
    with zf:
        try:
            members = _members(zf, where)
            if TREE_MEMBER not in members:
                raise StateFileError(f"{where}: not a state file (no {TREE_MEMBER}.npy)")
            info = members.pop(TREE_MEMBER)
            if info.file_size > MAX_TREE_BYTES + 1024:
                raise StateFileError(f"{where}: structure larger than "
                                     f"{MAX_TREE_BYTES >> 20} MiB")
            raw = _read(zf, info, where)
            if raw.dtype != np.uint8 or raw.ndim != 1:
                raise StateFileError(f"{where}: {TREE_MEMBER}.npy is not UTF-8 bytes")
            try:
                doc = json.loads(raw.tobytes().decode("utf-8"))
            except (UnicodeDecodeError, ValueError, RecursionError) as e:
                raise StateFileError(f"{where}: structure is not valid JSON: "
                                     f"{' '.join(str(e).split())[:120]}") from None
            if not isinstance(doc, dict) or doc.get("format") != FORMAT or "tree" not in doc:
                raise StateFileError(f"{where}: not a {FORMAT} file")
            if doc.get("version") != VERSION:
                raise StateFileError(f"{where}: state file version {doc.get('version')!r}, "
                                     f"this qoselm-mj reads version {VERSION}")
            arrays = {name: _read(zf, info, where) for name, info in members.items()}
        except (zipfile.BadZipFile, EOFError, OSError, NotImplementedError, RuntimeError) as e:
            raise StateFileError(f"{where}: damaged: {' '.join(str(e).split())}") from None
    used: set = set()
    tree = _decode(doc["tree"], arrays, used, "state", 0)
    if used != set(arrays):
        raise StateFileError(f"{where}: arrays not referenced by the structure: "
                             f"{', '.join(sorted(set(arrays) - used))}")
    return tree


def load(path, max_bytes: int | None = None):
    """Read a state file (regular file only); StateFileError on any problem."""
    p = Path(path)
    try:
        if p.is_symlink() or not p.is_file():
            raise StateFileError(f"{p}: not a regular file")
        size = p.stat().st_size
        if max_bytes is not None and size > max_bytes:
            raise StateFileError(f"{p}: {size} bytes, more than a state file may hold")
        return decode(p, str(p))
    except OSError as e:
        raise StateFileError(f"{p}: cannot read: {e.strerror or e}") from None


def read_arrays(path, kinds: str = NUMERIC_KINDS + "U", max_bytes: int = 2**30) -> dict:
    """All arrays of an .npz file of plain arrays (no pickle; headers checked first)."""
    p = Path(path)
    where = str(p)
    try:
        if p.is_symlink() or not p.is_file():
            raise StateFileError(f"{p}: not a regular file")
        if p.stat().st_size == 0:
            raise StateFileError(f"{p}: empty file")
        with zipfile.ZipFile(p) as zf:
            members = _members(zf, where, kinds, max_bytes)
            return {name: _read(zf, info, where) for name, info in members.items()}
    except (zipfile.BadZipFile, EOFError, NotImplementedError, RuntimeError, ValueError) as e:
        if isinstance(e, StateFileError):
            raise
        raise StateFileError(f"{p}: damaged (not a readable .npz: "
                             f"{' '.join(str(e).split())})") from None
    except OSError as e:
        raise StateFileError(f"{p}: cannot read: {e.strerror or e}") from None


def equal(a, b) -> bool:
    """Bit-exact equality of two state trees (arrays: dtype, shape, bytes; NaN == NaN)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.dtype == b.dtype
                and a.shape == b.shape and a.tobytes() == b.tobytes())
    if type(a) is not type(b) and not (isinstance(a, float) and isinstance(b, float)):
        return False
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(equal(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return len(a) == len(b) and all(equal(x, y) for x, y in zip(a, b))
    if isinstance(a, float):
        return (math.isnan(a) and math.isnan(b)) or (a == b and math.copysign(1, a)
                                                     == math.copysign(1, b))
    return a == b


# ------------------------------------------------------------------------------ generators

_U32, _U64, _U128 = 2**32 - 1, 2**64 - 1, 2**128 - 1
_BUFFERED = {"has_uint32": (0, 1), "uinteger": (0, _U32)}
# What numpy's bit generators accept as `state`, checked as the generators themselves would
# (and more strictly: numpy trusts an index such as MT19937's `pos` or Philox's
# `buffer_pos` and reads memory at it, so a crafted one crashes the process).
GENERATOR_STATES = {
    "MT19937": {"state": {"key": ((624,), _U32), "pos": (0, 624)}},
    "PCG64": {"state": {"state": (0, _U128), "inc": (0, _U128)}, **_BUFFERED},
    "PCG64DXSM": {"state": {"state": (0, _U128), "inc": (0, _U128)}, **_BUFFERED},
    "Philox": {"state": {"counter": ((4,), _U64), "key": ((2,), _U64)},
               "buffer": ((4,), _U64), "buffer_pos": (0, 4), **_BUFFERED},
    "SFC64": {"state": {"state": ((4,), _U64)}, **_BUFFERED},
}
_LEGACY_GAUSS = {"has_gauss": (0, 1)}  # numpy.random.RandomState's extra entries


def _check_fields(node, spec: dict, where: str) -> None:
    if not isinstance(node, dict) or set(node) != set(spec):
        got = sorted(node) if isinstance(node, dict) else type(node).__name__
        raise StateFileError(f"{where}: expected the entries {', '.join(sorted(spec))}, "
                             f"got {got}"[:240])
    for k, want in spec.items():
        v, at = node[k], f"{where}.{k}"
        if isinstance(want, dict):
            _check_fields(v, want, at)
        elif isinstance(want[0], tuple):  # (shape, largest value): an unsigned int array
            shape, top = want
            if not isinstance(v, np.ndarray) or v.dtype.kind not in "iu" or v.shape != shape:
                raise StateFileError(f"{at}: expected an integer array of shape {shape}")
            if v.size and (int(v.min()) < 0 or int(v.max()) > top):
                raise StateFileError(f"{at}: values outside 0..{top}")
        else:
            lo, hi = want
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) \
                    or not lo <= int(v) <= hi:
                raise StateFileError(f"{at}: {str(v)[:40]!r} is not an integer in "
                                     f"{lo}..{hi}")


def check_generator_state(state, where: str = "random state", legacy: bool = False) -> None:
    """Raise StateFileError (one line) unless `state` is a numpy bit generator's state that
    the generator can take safely: a known generator, exactly its entries, every integer
    in its range and every array of its shape.  legacy: numpy.random.RandomState's form
    (the bit generator's entries plus has_gauss and gauss)."""
    if not isinstance(state, dict):
        raise StateFileError(f"{where}: expected a table, got {type(state).__name__}")
    name = state.get("bit_generator")
    if not isinstance(name, str) or name not in GENERATOR_STATES:
        raise StateFileError(f"{where}: unknown random generator {str(name)[:40]!r} (one of "
                             f"{', '.join(GENERATOR_STATES)})")
    spec = dict(GENERATOR_STATES[name])
    rest = {k: v for k, v in state.items() if k != "bit_generator"}
    if legacy and ("has_gauss" in rest or "gauss" in rest):
        gauss = rest.pop("gauss", None)
        if isinstance(gauss, bool) or not isinstance(gauss, (int, float, np.floating)) \
                or not math.isfinite(gauss):
            raise StateFileError(f"{where}.gauss: {str(gauss)[:40]!r} is not a finite number")
        spec.update(_LEGACY_GAUSS)
    _check_fields(rest, spec, where)


# ------------------------------------------------------------------------------ old pickles

_PLAIN_DTYPE = r"[<>|=]?(b1|\?|[iu][1248]|f[248]|c(8|16)|U\d{1,6})"
_GLOBALS = {  # what numpy and the standard library put into a pickle of plain data
    ("numpy.core.multiarray", "_reconstruct"): "reconstruct",
    ("numpy._core.multiarray", "_reconstruct"): "reconstruct",
    ("numpy.core.multiarray", "scalar"): "scalar",
    ("numpy._core.multiarray", "scalar"): "scalar",
    ("numpy.core.numeric", "_frombuffer"): "frombuffer",
    ("numpy._core.numeric", "_frombuffer"): "frombuffer",
    ("numpy", "ndarray"): "ndarray", ("numpy", "dtype"): "dtype",
    ("collections", "OrderedDict"): "OrderedDict",
    ("_codecs", "encode"): "encode",  # protocol 2's bytes: encode(text, "latin1")
    ("__builtin__", "bytes"): "bytes", ("builtins", "bytes"): "bytes",  # and its b""
}


class _Global(str):
    """A pickle's reference to one of _GLOBALS (a name, never the object itself)."""


class _Pending:
    """A numpy dtype or array a pickle is building (made only from checked parts)."""

    def __init__(self, kind, value):
        self.kind, self.value = kind, value


def _plain_dtype(spec, where) -> np.dtype:
    import re

    if isinstance(spec, _Pending) and spec.kind == "dtype":
        return spec.value
    if not isinstance(spec, str) or not re.fullmatch(_PLAIN_DTYPE, spec):
        raise StateFileError(f"{where}: holds an array of dtype {str(spec)[:40]!r}; only "
                             f"plain numeric, bool and string arrays are read")
    return np.dtype(spec)


def _array_from(data, dtype: np.dtype, shape, fortran, where, max_bytes) -> np.ndarray:
    if not (isinstance(shape, tuple) and all(isinstance(d, int) and not isinstance(d, bool)
                                             and 0 <= d < 2**40 for d in shape)):
        raise StateFileError(f"{where}: an array with shape {str(shape)[:40]}")
    n = math.prod(shape) * dtype.itemsize
    if n > max_bytes:
        raise StateFileError(f"{where}: an array larger than {max_bytes >> 20} MiB")
    if not isinstance(data, (bytes, bytearray)) or len(data) != n:
        raise StateFileError(f"{where}: an array whose data is not {n} raw bytes (object "
                             f"arrays are not read)")
    return np.frombuffer(bytes(data), dtype).reshape(shape, order="F" if fortran else "C").copy()


def read_plain_pickle(path, max_bytes: int = 2**31):
    """The data in a pickle of plain data (dicts, lists, tuples, numbers, strings, numpy
    arrays and scalars of plain dtypes) -- read WITHOUT unpickling: the opcodes are
    interpreted here (pickletools parses them), no class is looked up and no callable is
    called; numpy arrays and dtypes are rebuilt from their raw bytes and dtype names after
    checking them.  Anything else is refused with a one-line StateFileError.  For old runs'
    checkpoint.pkl files, whose agents this version reads as arrays."""
    import pickletools

    p = Path(path)
    where = str(p)
    try:
        data = p.read_bytes()
    except OSError as e:
        raise StateFileError(f"{p}: cannot read: {e.strerror or e}") from None
    stack: list = []
    marks: list = []
    memo: dict = {}

    def pop_mark():
        if not marks:
            raise StateFileError(f"{where}: damaged pickle (no mark)")
        at = marks.pop()
        items = stack[at:]
        del stack[at:]
        return items

    def reduce(func, args):
        if not isinstance(func, _Global) or not isinstance(args, tuple):
            raise StateFileError(f"{where}: damaged pickle (a call of a non-global)")
        if func == "dtype":
            if len(args) < 1:
                raise StateFileError(f"{where}: damaged pickle (dtype without a name)")
            return _Pending("dtype", _plain_dtype(args[0], where))
        if func == "reconstruct":
            if not args or args[0] != "ndarray":
                raise StateFileError(f"{where}: reconstructs something other than an array")
            return _Pending("array", None)
        if func == "scalar":
            if len(args) != 2:
                raise StateFileError(f"{where}: damaged pickle (a numpy scalar)")
            dt = _plain_dtype(args[0], where)
            return _array_from(args[1], dt, (), False, where, max_bytes)[()]
        if func == "frombuffer":
            if len(args) != 4:
                raise StateFileError(f"{where}: damaged pickle (an array buffer)")
            return _array_from(args[0], _plain_dtype(args[1], where), args[2], args[3] == "F",
                               where, max_bytes)
        if func == "encode":
            if len(args) != 2 or not isinstance(args[0], str) or args[1] != "latin1":
                raise StateFileError(f"{where}: damaged pickle (bytes)")
            return args[0].encode("latin1")
        if func == "bytes":
            if args:
                raise StateFileError(f"{where}: damaged pickle (bytes)")
            return b""
        if func == "OrderedDict":
            if args:
                raise StateFileError(f"{where}: damaged pickle (an OrderedDict)")
            return {}
        raise StateFileError(f"{where}: holds a {func}; only plain data is read")

    def build(obj, state):
        if not isinstance(obj, _Pending):
            raise StateFileError(f"{where}: holds an object with a state; only plain data "
                                 f"is read")
        if obj.kind == "dtype":
            # (version, byte order, subarray, names, fields, elsize, alignment, flags):
            # anything but the byte order would make a structured or object dtype.
            if not (isinstance(state, tuple) and len(state) >= 5 and state[1] in "<>|="
                    and state[2] is None and state[3] is None and state[4] is None):
                raise StateFileError(f"{where}: holds a structured or object dtype; only "
                                     f"plain numeric, bool and string arrays are read")
            if state[1] in "<>" and obj.value.byteorder not in "|":
                obj.value = obj.value.newbyteorder(state[1])
            return obj
        if not (isinstance(state, tuple) and len(state) == 5):
            raise StateFileError(f"{where}: damaged pickle (an array state)")
        _, shape, dt, fortran, raw = state
        return _array_from(raw, _plain_dtype(dt, where), shape, bool(fortran), where,
                           max_bytes)

    try:
        for op, arg, _pos in pickletools.genops(data):
            name = op.name
            if name in ("PROTO", "FRAME"):
                continue
            if name == "STOP":
                break
            if name == "MARK":
                marks.append(len(stack))
            elif name in ("EMPTY_DICT",):
                stack.append({})
            elif name == "EMPTY_LIST":
                stack.append([])
            elif name == "EMPTY_TUPLE":
                stack.append(())
            elif name == "TUPLE":
                stack.append(tuple(pop_mark()))
            elif name in ("TUPLE1", "TUPLE2", "TUPLE3"):
                k = int(name[-1])
                if len(stack) < k:
                    raise StateFileError(f"{where}: damaged pickle (stack)")
                items = tuple(stack[-k:])
                del stack[-k:]
                stack.append(items)
            elif name in ("LIST",):
                stack.append(pop_mark())
            elif name == "DICT":
                items = pop_mark()
                stack.append(dict(zip(items[::2], items[1::2])))
            elif name in ("SETITEM", "SETITEMS"):
                items = stack[-2:] if name == "SETITEM" else pop_mark()
                if name == "SETITEM":
                    del stack[-2:]
                target = stack[-1]
                if not isinstance(target, dict) or len(items) % 2:
                    raise StateFileError(f"{where}: damaged pickle (items of a non-dict)")
                for k, v in zip(items[::2], items[1::2]):
                    if not isinstance(k, (str, int, float, bool, tuple, type(None))):
                        raise StateFileError(f"{where}: a dict key that is not plain data")
                    target[k] = v
            elif name in ("APPEND", "APPENDS"):
                items = [stack.pop()] if name == "APPEND" else pop_mark()
                if not isinstance(stack[-1], list):
                    raise StateFileError(f"{where}: damaged pickle (append to a non-list)")
                stack[-1].extend(items)
            elif name == "MEMOIZE":
                memo[len(memo)] = stack[-1]
            elif name in ("PUT", "BINPUT", "LONG_BINPUT"):
                memo[int(arg)] = stack[-1]
            elif name in ("GET", "BINGET", "LONG_BINGET"):
                if int(arg) not in memo:
                    raise StateFileError(f"{where}: damaged pickle (memo)")
                stack.append(memo[int(arg)])
            elif name == "NONE":
                stack.append(None)
            elif name in ("NEWTRUE", "NEWFALSE"):
                stack.append(name == "NEWTRUE")
            elif name in ("INT", "BININT", "BININT1", "BININT2", "LONG", "LONG1", "LONG4",
                          "FLOAT", "BINFLOAT", "UNICODE", "BINUNICODE", "SHORT_BINUNICODE",
                          "BINUNICODE8", "BINBYTES", "SHORT_BINBYTES", "BINBYTES8",
                          "BINSTRING", "SHORT_BINSTRING", "STRING"):
                stack.append(arg)
            elif name == "BYTEARRAY8":
                stack.append(bytes(arg))
            elif name in ("GLOBAL", "STACK_GLOBAL"):
                if name == "GLOBAL":
                    module, _, qual = str(arg).partition(" ")
                else:
                    qual, module = stack.pop(), stack.pop()
                key = (module, qual)
                if key not in _GLOBALS:
                    raise StateFileError(f"{where}: holds a {str(module)[:60]}."
                                         f"{str(qual)[:60]} object; only arrays, numbers and "
                                         f"strings are read from an old checkpoint")
                stack.append(_Global(_GLOBALS[key]))
            elif name == "REDUCE":
                args = stack.pop()
                stack.append(reduce(stack.pop(), args))
            elif name == "BUILD":
                state = stack.pop()
                stack.append(build(stack.pop(), state))
            elif name == "POP":
                stack.pop()
            elif name == "POP_MARK":
                pop_mark()
            elif name == "DUP":
                stack.append(stack[-1])
            else:
                raise StateFileError(f"{where}: holds pickle code {name}, which plain data "
                                     f"does not need; not read")
    except StateFileError:
        raise
    except (ValueError, IndexError, TypeError, KeyError, OverflowError, MemoryError) as e:
        raise StateFileError(f"{where}: damaged pickle: {' '.join(str(e).split())[:120]}") \
            from None
    if len(stack) != 1 or marks:
        raise StateFileError(f"{where}: damaged pickle (ends with {len(stack)} values)")

    def plain(node, depth=0):
        if depth > MAX_DEPTH:
            raise StateFileError(f"{where}: nested more than {MAX_DEPTH} levels deep")
        if isinstance(node, (_Pending, _Global)) and not isinstance(node, str) or \
                isinstance(node, _Pending):
            raise StateFileError(f"{where}: damaged pickle (an unfinished numpy object)")
        if isinstance(node, dict):
            return {k: plain(v, depth + 1) for k, v in node.items()}
        if isinstance(node, (list, tuple)):
            return [plain(v, depth + 1) for v in node]
        if isinstance(node, bytes):
            raise StateFileError(f"{where}: holds raw bytes; only plain data is read")
        if isinstance(node, np.generic):
            return node.item()
        return str(node) if isinstance(node, _Global) else node

    return plain(stack[0])
