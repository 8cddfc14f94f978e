"""Edits of hand-written scenario files that leave everything else in the file untouched.

The file is parsed with expat only to find byte offsets of elements; an edit rewrites one
start tag (or inserts / deletes one element) in the original bytes, so comments,
formatting, attribute order and unrelated elements stay exactly as the user wrote them.
The edited text is re-checked with `scenario.load_scenario` before it replaces the file.
"""

from __future__ import annotations

import math
import os
import re
import stat
import tempfile
import xml.parsers.expat
from dataclasses import dataclass
from pathlib import Path

from ..errors import QoselmError
from ..fileio import check_writable
from .scenario import ScenarioError, load_scenario


class EditError(QoselmError, ValueError):
    """An edit cannot be made (one-line message)."""


# Names an edit writes into a file: letters, digits, _ . - (no quotes, no markup).
NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_.\-]{0,99}")


def check_name(name: str) -> str:
    if not isinstance(name, str) or not NAME.fullmatch(name):
        raise EditError(f"invalid name {str(name)[:60]!r}: a name starts with a letter or _ "
                        f"and holds only letters, digits, _ . and - (at most 100)")
    return name


@dataclass
class _Element:
    tag: str
    attrs: dict
    start: int  # byte offset of '<'
    start_end: int  # byte offset just past the start tag's '>'
    end: int  # byte offset just past the element (its end tag, or the start tag if empty)
    parent: int | None  # index of the parent element
    line: int


def _tag_end(data: bytes, i: int) -> int:
    """Offset just past the '>' that closes the tag starting at data[i] == '<'."""
    quote = None
    j = i + 1
    while j < len(data):
        c = data[j:j + 1]
        if quote:
            if c == quote:
                quote = None
        elif c in (b'"', b"'"):
            quote = c
        elif c == b">":
            return j + 1
        j += 1
    raise EditError("unterminated tag")


def _elements(data: bytes) -> list[_Element]:
    parser = xml.parsers.expat.ParserCreate()
    out: list[_Element] = []
    stack: list[int] = []

    def start(tag, attrs):
        i = parser.CurrentByteIndex
        se = _tag_end(data, i)
        out.append(_Element(tag, attrs, i, se, se, stack[-1] if stack else None,
                            parser.CurrentLineNumber))
        stack.append(len(out) - 1)

    def end(tag):
        k = stack.pop()
        el = out[k]
        i = parser.CurrentByteIndex
        if data[el.start_end - 2:el.start_end - 1] == b"/":  # empty element <x .../>
            el.end = el.start_end
        else:
            el.end = _tag_end(data, i)

    parser.StartElementHandler = start
    parser.EndElementHandler = end
    try:
        parser.Parse(data, True)
    except xml.parsers.expat.ExpatError as e:
        raise EditError(f"not well-formed XML: {e}") from None
    return out


def _fmt(v: float) -> str:
    return f"{v:.10g}"


def _set_attr(tag_text: str, name: str, value: str | None) -> str:
    """Set (or with value None, remove) one attribute in a start tag's text."""
    pat = re.compile(r"(\s+)" + re.escape(name) + r"\s*=\s*(\"[^\"]*\"|'[^']*')")
    m = pat.search(tag_text)
    if value is None:
        return tag_text[:m.start()] + tag_text[m.end():] if m else tag_text
    if m:
        return tag_text[:m.start()] + f'{m.group(1)}{name}="{value}"' + tag_text[m.end():]
    close = len(tag_text) - (2 if tag_text.endswith("/>") else 1)
    head = tag_text[:close].rstrip()
    return head + f' {name}="{value}"' + tag_text[len(head):]


def _run_holding(p: Path) -> Path | None:
    """The run directory `p` lies in (its scenario.xml or arenas/NNNNNN.xml), else None.
    (A folder with config.toml beside the run's own records; training/ is a later layer.)"""
    for d in (p.parent, p.parent.parent):
        if (d / "config.toml").is_file() and any(
                (d / n).exists() for n in ("scenario.json", "checkpoint.npz", "status.json")):
            if d == p.parent or p.parent.name == "arenas":
                return d
    return None


class ScenarioEditor:
    """Load a scenario file's text, apply edits, check, and write."""

    ORIENTATION = ("quat", "axisangle", "xyaxes", "zaxis", "euler")

    def __init__(self, path):
        self.path = Path(path)
        if not self.path.exists():
            raise EditError(f"{self.path}: no such file")
        if not self.path.is_file():
            raise EditError(f"{self.path}: not a regular file")
        from .scenario import MAX_FILE_BYTES

        try:
            if self.path.stat().st_size > MAX_FILE_BYTES:
                raise EditError(f"{self.path}: scenario files are limited to "
                                f"{MAX_FILE_BYTES / 1e6:.0f} MB")
            self.data = self.path.read_bytes()
        except OSError as e:
            raise EditError(f"{self.path}: cannot read: {e.strerror or e}") from None
        try:
            self.data.decode("utf-8")
        except UnicodeDecodeError:
            raise EditError(f"{self.path}: not UTF-8 text") from None
        self._reparse()

    @classmethod
    def from_bytes(cls, path, data: bytes) -> "ScenarioEditor":
        """An editor over `data`, the text of the file at `path` as read earlier (the
        studio edits the bytes it opened, not what is on disk now); `path` places the
        temporary file of save()'s check, so <include>s resolve."""
        ed = cls.__new__(cls)
        ed.path = Path(path)
        ed.data = bytes(data)
        try:
            ed.data.decode("utf-8")
        except UnicodeDecodeError:
            raise EditError(f"{ed.path}: not UTF-8 text") from None
        ed._reparse()
        return ed

    def editable(self, name: str) -> str | None:
        """None if `name` is a geom or site this editor can edit, else why not (one line)."""
        try:
            self._find(name)
        except EditError as e:
            return str(e)
        return None

    def _reparse(self):
        try:
            self.els = _elements(self.data)
        except EditError as e:
            raise EditError(f"{self.path}: {e}") from None
        if not self.els or self.els[0].tag != "mujoco":
            root = self.els[0].tag if self.els else "nothing"
            raise EditError(f"{self.path}: root element is <{root}>, expected <mujoco>")
        comp = [e for e in self.els if e.tag == "compiler" and "angle" in e.attrs]
        self.radians = bool(comp) and comp[-1].attrs["angle"].lower().startswith("rad")

    # -- lookups -------------------------------------------------------------------------

    def _find(self, name: str) -> tuple[int, _Element]:
        hits = [(i, e) for i, e in enumerate(self.els) if e.attrs.get("name") == name
                and e.tag in ("geom", "site")]
        if not hits:
            raise EditError(f"{self.path}: no geom or site named '{name}'")
        if len(hits) > 1:
            raise EditError(f"{self.path}: several elements named '{name}'")
        i, e = hits[0]
        parent = self.els[e.parent] if e.parent is not None else None
        if parent is None or parent.tag != "worldbody":
            where = f"<{parent.tag} name='{parent.attrs.get('name', '')}'>" if parent else "the root"
            raise EditError(f"{self.path}:{e.line}: '{name}' is inside {where}, not directly "
                            f"in <worldbody>; edit it by hand")
        return i, e

    def _worldbody(self) -> _Element:
        wb = [e for e in self.els if e.tag == "worldbody"]
        if not wb:
            raise EditError(f"{self.path}: no <worldbody>")
        return wb[0]

    def _rewrite_tag(self, el: _Element, changes: dict[str, str | None]):
        text = self.data[el.start:el.start_end].decode("utf-8")
        for k, v in changes.items():
            text = _set_attr(text, k, v)
        self.data = self.data[:el.start] + text.encode("utf-8") + self.data[el.start_end:]
        self._reparse()

    def _yaw_value(self, deg: float) -> str:
        return _fmt(math.radians(deg) if self.radians else deg)

    def _orientation_changes(self, yaw_deg: float) -> dict:
        ch = {k: None for k in self.ORIENTATION}
        ch["euler"] = f"0 0 {self._yaw_value(yaw_deg)}"
        return ch

    @staticmethod
    def _floats(text: str | None, n: int, default: float = 0.0) -> list[float]:
        vals = [float(v) for v in (text or "").split()]
        return (vals + [default] * n)[:n]

    # -- edits -----------------------------------------------------------------------------

    def move(self, name: str, x: float, y: float, yaw: float | None = None):
        """Move a box, the start or the goal to (x, y); optionally set its yaw (degrees)."""
        _, e = self._find(name)
        z = self._floats(e.attrs.get("pos"), 3)[2]
        ch = {"pos": f"{_fmt(x)} {_fmt(y)} {_fmt(z)}"}
        if yaw is not None:
            ch.update(self._orientation_changes(yaw))
        self._rewrite_tag(e, ch)

    def rotate(self, name: str, yaw: float):
        _, e = self._find(name)
        self._rewrite_tag(e, self._orientation_changes(yaw))

    def resize(self, name: str, hx: float | None = None, hy: float | None = None,
               height: float | None = None, radius: float | None = None):
        """Set a box's half-extents (and height) or the goal's radius."""
        _, e = self._find(name)
        if e.tag == "site":
            if radius is None:
                raise EditError(f"{self.path}: '{name}' is a site; resize it with --radius")
            size = self._floats(e.attrs.get("size"), 3, 0.005)
            size[0] = radius
            n = max(1, len((e.attrs.get("size") or "").split()))
            self._rewrite_tag(e, {"size": " ".join(_fmt(v) for v in size[:n])})
            return
        if radius is not None:
            raise EditError(f"{self.path}: '{name}' is a geom; resize it with --size")
        size = self._floats(e.attrs.get("size"), 3, 0.25)
        pos = self._floats(e.attrs.get("pos"), 3)
        ch = {}
        if hx is not None:
            size[0] = hx
        if hy is not None:
            size[1] = hy
        if height is not None:
            size[2] = height / 2
            pos[2] = height / 2
            ch["pos"] = " ".join(_fmt(v) for v in pos)
        ch["size"] = " ".join(_fmt(v) for v in size)
        self._rewrite_tag(e, ch)

    def remove(self, name: str):
        """Delete a box (its whole line, if it stands alone on it)."""
        _, e = self._find(name)
        if e.tag == "site" and name in ("start", "goal"):
            raise EditError(f"{self.path}: the '{name}' site cannot be removed, only moved")
        a, b = e.start, e.end
        line_start = self.data.rfind(b"\n", 0, a) + 1
        line_end = self.data.find(b"\n", b)
        line_end = len(self.data) if line_end < 0 else line_end
        if not self.data[line_start:a].strip() and not self.data[b:line_end].strip():
            a, b = line_start, min(len(self.data), line_end + 1)
        self.data = self.data[:a] + self.data[b:]
        self._reparse()

    def add_box(self, name: str, x: float, y: float, hx: float, hy: float,
                yaw: float = 0.0, height: float = 0.5):
        """Append a box obstacle at the end of <worldbody>, indented like its siblings."""
        check_name(name)
        if any(e.attrs.get("name") == name for e in self.els):
            raise EditError(f"{self.path}: an element named '{name}' already exists")
        wb = self._worldbody()
        has_class = any(e.tag == "default" and e.attrs.get("class") == "obstacle"
                        for e in self.els)
        kids = [e for e in self.els if e.parent is not None and self.els[e.parent] is wb]
        indent = b"    "
        if kids:
            ls = self.data.rfind(b"\n", 0, kids[-1].start) + 1
            indent = self.data[ls:kids[-1].start] if not self.data[ls:kids[-1].start].strip() else indent
        attrs = [f'name="{name}"', 'class="obstacle"' if has_class else 'type="box"',
                 f'pos="{_fmt(x)} {_fmt(y)} {_fmt(height / 2)}"',
                 f'size="{_fmt(hx)} {_fmt(hy)} {_fmt(height / 2)}"']
        if yaw:
            attrs.append(f'euler="0 0 {self._yaw_value(yaw)}"')
        line = indent + f"<geom {' '.join(attrs)}/>".encode("utf-8")
        # Insert before the line holding </worldbody> (or just before the tag).
        close = self.data.rfind(b"</worldbody", 0, wb.end)
        ls = self.data.rfind(b"\n", 0, close) + 1
        if not self.data[ls:close].strip():
            self.data = self.data[:ls] + line + b"\n" + self.data[ls:]
        else:
            self.data = self.data[:close] + line + b"\n" + self.data[close:]
        self._reparse()

    # -- output -----------------------------------------------------------------------------

    def save(self, out=None, force: bool = False):
        """Check the edited scenario, then atomically write it (to `out` or in place).

        An existing `out` is replaced only with force.  A symbolic link (the file edited
        in place, or `out`) stays a link: its target is edited."""
        if out is not None and Path(out).is_dir():
            raise EditError(f"{out}: is a directory")
        if out is not None and Path(out).exists() and not force and not (
                os.path.samefile(out, self.path)):
            raise EditError(f"{out}: already exists (use --force to overwrite it)")
        target = Path(os.path.realpath(out if out else self.path))
        run = _run_holding(target)
        if run is not None:
            raise EditError(f"{out if out else self.path}: a file of the run {run} (its own "
                            f"copy, checked against its sha256); edit the original or a copy "
                            f"outside the run")
        try:
            check_writable(target)
        except OSError as e:
            raise EditError(str(e)) from None
        # The check runs on a temporary file beside the original, so <include>s resolve.
        fd, tmp = tempfile.mkstemp(prefix=f".{self.path.stem}.", suffix=".edit.xml",
                                   dir=target.parent)
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(self.data)
            # The edited file keeps the permissions of the file it replaces.
            src = target if target.exists() else self.path
            os.chmod(tmp, stat.S_IMODE(os.stat(src).st_mode))
            try:
                load_scenario(tmp)
            except ScenarioError as e:
                msg = str(e).replace(tmp, str(target))
                raise EditError(f"edit rejected, nothing written: {msg}") from None
            st = os.stat(target) if target.exists() else None
            in_place = st is not None and st.st_nlink > 1  # a rename would break hard links
            if st is not None and not in_place and (st.st_uid, st.st_gid) != \
                    (os.getuid(), os.getgid()):
                try:  # the edited file keeps its owner
                    os.chown(tmp, st.st_uid, st.st_gid)
                except PermissionError:
                    in_place = True
            if in_place:  # (checked above; written over the same inode)
                with open(target, "r+b") as f:
                    f.write(self.data)
                    f.truncate()
                    f.flush()
                    os.fsync(f.fileno())
            else:
                os.replace(tmp, target)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
        return load_scenario(Path(out) if out else self.path)
