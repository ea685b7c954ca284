"""One validation layer for everything a user hands jaxview: bounded YAML, and
typed, ranged numbers with messages that name the file, the field and the
allowed range.

Bounded YAML (`load_yaml`): a document over ``MAX_YAML_BYTES`` is refused before
parsing; aliases (``*ref``, the "billion laughs" expansion) are refused; nesting
deeper than ``MAX_DEPTH`` is refused before Python's recursion limit is reached;
integers of more than ``MAX_INT_DIGITS`` digits are refused before conversion.

Numbers (`number`, `numbers`): finite, of the right kind (a bool is not a
number; an integer field takes only integral values), within ``[lo, hi]``
(``lo_open``: ``lo`` itself excluded).
"""

from __future__ import annotations

import collections.abc
import math
import numbers as _numbers
from pathlib import Path
from typing import Any

import yaml

MAX_YAML_BYTES = 1 << 20  # 1 MiB: scenes with thousands of planes fit
MAX_DEPTH = 32
MAX_INT_DIGITS = 15
MAX_COORD = 1000.0  # m: any position, size or workspace bound beyond this is a typo, not a room
MAX_RESTARTS = 1 << 16  # global-search restarts per call
MAX_MAP_RESOLUTION = 4096  # cells per side of a cost map or slice: 4096^2 x 3 float32 = 200 MB of positions
MAX_VOLUME_RESOLUTION = 256  # cells per side of a cost volume: 256^3 x 3 float32 = 200 MB


class _BoundedLoader(yaml.SafeLoader):
    """PyYAML's safe loader without aliases, with a depth limit, bounded integers and no
    repeated keys (PyYAML keeps the last of them silently: a typo'd copy would win)."""

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise yaml.composer.ComposerError(None, None, "aliases (*name) are not allowed", event.start_mark)
        self._depth = getattr(self, "_depth", 0) + 1
        try:
            if self._depth > MAX_DEPTH:
                raise yaml.composer.ComposerError(
                    None, None, f"nesting deeper than {MAX_DEPTH} levels", self.peek_event().start_mark
                )
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen = set()
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=True)
                if not isinstance(key, collections.abc.Hashable):  # a list, a mapping, a !!set
                    continue  # PyYAML's own error ("found unhashable key") follows
                if key in seen:
                    raise yaml.constructor.ConstructorError(
                        None, None, f"the key {key!r} appears twice in one mapping", key_node.start_mark
                    )
                seen.add(key)
        return super().construct_mapping(node, deep=deep)

    def construct_yaml_int(self, node):
        digits = len(str(node.value))  # every character of the literal: 0x.., 0o.. and 0b.. too
        if digits > MAX_INT_DIGITS:
            raise yaml.constructor.ConstructorError(
                None,
                None,
                f"an integer literal of {digits} characters (at most {MAX_INT_DIGITS} digits)",
                node.start_mark,
            )
        return super().construct_yaml_int(node)


_BoundedLoader.add_constructor("tag:yaml.org,2002:int", _BoundedLoader.construct_yaml_int)


def load_yaml(text: str | bytes, source: str, error: type[ValueError]) -> Any:
    """Parse one bounded YAML document; any problem raises ``error`` naming ``source``."""
    if len(text) > MAX_YAML_BYTES:
        raise error(f"{source}: {len(text)} bytes is larger than the {MAX_YAML_BYTES} a YAML file may have")
    try:
        return yaml.load(text, Loader=_BoundedLoader)  # noqa: S506 (a SafeLoader subclass)
    except yaml.YAMLError as exc:
        raise error(f"{source}: not valid YAML: {exc}") from exc
    except RecursionError as exc:  # a parser path not covered by the depth limit
        raise error(f"{source}: nested too deeply") from exc
    except (ValueError, TypeError, KeyError, AttributeError, OverflowError, IndexError) as exc:
        # PyYAML's constructors raise these for explicit tags that do not fit their value
        # (``!!bool maybe``: KeyError, ``!!timestamp x``: AttributeError, ``!!int abc``: ValueError,
        # ``!!float ''`` or ``!!int '-'``: IndexError)
        raise error(
            f"{source}: not valid YAML: a tagged value that does not parse ({type(exc).__name__}: {exc})"
        ) from exc


def read_yaml(path: Path, kind: str, error: type[ValueError]) -> Any:
    """Read and parse a YAML file; a missing, oversized or bad file raises ``error`` naming it."""
    path = Path(path)
    if not path.is_file():
        raise error(f"{path}: {kind} file not found")
    size = path.stat().st_size
    if size > MAX_YAML_BYTES:
        raise error(f"{path}: {size} bytes is larger than the {MAX_YAML_BYTES} a {kind} file may have")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise error(f"{path}: unreadable {kind} file: {exc}") from exc
    return load_yaml(text, str(path), error)


MAX_NPZ_ELEMENTS = 10_000_000  # per array of a log read back (a 1 h flight at 120 Hz is 1.7 M numbers a (N, 4))


def npz_member_size(archive, member: str) -> tuple[int, int]:
    """(elements, bytes) of an .npz member (``archive``: the ``zipfile.ZipFile``), read from
    its .npy header without decompressing the data."""
    import numpy as np

    with archive.open(member) as fh:
        version = np.lib.format.read_magic(fh)
        read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        shape, _, dtype = read(fh)
    n = int(np.prod(shape, dtype=object)) if shape else 1
    return n, n * dtype.itemsize


def load_npz_arrays(path, keys, error: type[ValueError] = ValueError, max_elements: int = MAX_NPZ_ELEMENTS) -> dict:
    """The arrays ``keys`` of an .npz that has them (a missing one is left out), no pickles.
    Each array's size is read from its header before it is decompressed (a file of a few MB
    can hold GBs); a larger one, a file that is not an .npz archive, or a corrupt one raises
    ``error`` naming ``path``."""
    import numpy as np

    try:
        npz = np.load(path, allow_pickle=False)
    except Exception as exc:  # numpy and zipfile raise several types for a corrupt file
        raise error(f"{path}: not a readable npz archive: {type(exc).__name__}: {exc}") from exc
    if not isinstance(npz, np.lib.npyio.NpzFile):
        raise error(f"{path}: an .npz archive of named arrays is needed, not a single .npy array")
    out, refused, key = {}, None, None
    try:
        with npz:
            for key in keys:
                if key not in npz.files:
                    continue
                n, nbytes = npz_member_size(npz.zip, f"{key}.npy")
                if n > max_elements:
                    refused = f"{path}: array {key!r} holds {n} numbers, more than the {max_elements} allowed"
                elif nbytes > 8 * max_elements:  # a wide dtype ('V20000000') is GBs in few elements
                    refused = f"{path}: array {key!r} holds {nbytes} bytes, more than {8 * max_elements}"
                if refused is not None:
                    break
                out[key] = np.asarray(npz[key])
    except Exception as exc:  # numpy's own ValueErrors too (a pickled member, truncated data): named here
        what = "not a readable npz archive" if key is None else f"array {key!r} is not readable"
        raise error(f"{path}: {what}: {type(exc).__name__}: {exc}") from exc
    if refused is not None:
        raise error(refused)
    return out


def _range_text(lo, hi, lo_open: bool) -> str:
    left = "(" if lo_open else "["
    return f"{left}{'-inf' if lo is None else f'{lo:g}'}, {'inf' if hi is None else f'{hi:g}'}]"


def number(
    value: Any,
    where: str,
    field: str,
    error: type[ValueError] = ValueError,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    integer: bool = False,
) -> float | int:
    """``value`` as a finite float (or int) within [lo, hi], else ``error`` naming ``where`` and ``field``."""
    kind = "an integer" if integer else "a number"
    allowed = f"{kind} in {_range_text(lo, hi, lo_open)}"
    if isinstance(value, bool) or not isinstance(value, _numbers.Real):  # numpy scalars are Real
        raise error(f"{where}: field {field!r} must be {allowed}, got {value!r}"[:300])
    try:
        v = float(value)
    except OverflowError:
        v = math.inf
    if not math.isfinite(v):
        raise error(f"{where}: field {field!r} must be {allowed}, got a non-finite value ({value!r})")
    if integer and v != int(v):
        raise error(f"{where}: field {field!r} must be {allowed}, got {value!r}")
    if (lo is not None and (v < lo or (lo_open and v == lo))) or (hi is not None and v > hi):
        raise error(f"{where}: field {field!r} must be {allowed}, got {value!r}")
    return int(v) if integer else v


def numbers(
    value: Any, n: int | None, where: str, field: str, error: type[ValueError] = ValueError, **bounds: Any
) -> tuple[float, ...]:
    """A list of ``n`` numbers (any length for None), each checked by `number`."""
    if not isinstance(value, (list, tuple)):
        raise error(f"{where}: field {field!r} must be a list of numbers, got {value!r}"[:300])
    if n is not None and len(value) != n:
        raise error(f"{where}: field {field!r} must have {n} numbers, got {len(value)}")
    return tuple(number(v, where, field, error, **bounds) for v in value)
