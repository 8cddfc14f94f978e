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

FORMAT = "qoselm-mj-state"
VERSION = 1
TREE_MEMBER = "tree"
ARRAY_KEY = "$array"
NUMERIC_KINDS = "biufc"
MAX_DEPTH = 64
MAX_TREE_BYTES = 64 * 2**20
MAX_ARRAY_BYTES = 8 * 2**30  # all arrays of one file together


class StateFileError(ValueError):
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
    for info in zf.infolist():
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
        total += int(np.prod(shape, dtype=object)) * dtype.itemsize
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
