"""The one place that knows the MAVLink dialect.

``rocketalign.xml`` (next to this file, shipped as package data) includes pymavlink's
``common.xml`` and adds our messages in the id range 50100-50999. The Python module is generated
from it with pymavlink's own ``mavgen`` at first use and cached outside the repository, under
``$XDG_CACHE_HOME/rocketalign/dialect`` (default ``~/.cache/rocketalign/dialect``), in a file named
by a hash of the XML, the XML files it includes and the pymavlink version: editing the XML or
upgrading pymavlink regenerates it, nothing is ever hand-edited or committed.

Everything else imports the generated module through :func:`load` and the names below.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import io
import os
import re
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Optional

from ...align.solution import PHASES  # the core's phases; the dialect's PHASE enum numbers them

XML_PATH = Path(__file__).with_name("rocketalign.xml")
DIALECT_NAME = "rocketalign"

#: our messages (names as in rocketalign.xml)
DRIFT_ESTIMATE = "ROCKETALIGN_DRIFT_ESTIMATE"
ALIGN_STATUS = "ROCKETALIGN_ALIGN_STATUS"
INPUT_STATUS = "ROCKETALIGN_INPUT_STATUS"

#: alignment phase names of the core -> ROCKETALIGN_PHASE values
PHASE_CODE = {p: i for i, p in enumerate(PHASES)}

_lock = threading.Lock()
_module = None


def _pymavlink_dir() -> Path:
    import pymavlink

    return Path(pymavlink.__file__).parent


def _includes(xml_text: str):
    return re.findall(r"<include>\s*([^<\s]+)\s*</include>", xml_text)


def _resolve_include(name: str, base: Path) -> Path:
    """Includes resolve next to the including file first, then in pymavlink's own definitions."""
    for d in (base, _pymavlink_dir() / "dialects" / "v20", _pymavlink_dir().parent / "message_definitions" / "v1.0"):
        p = (d / name).resolve()
        if p.exists():
            return p
    raise FileNotFoundError(f"MAVLink include {name!r} of {base} not found (pymavlink installed?)")


def _include_closure(path: Path, seen=None) -> list:
    """The XML file and everything it includes, transitively (for the cache key)."""
    seen = [] if seen is None else seen
    if path in seen:
        return seen
    seen.append(path)
    for inc in _includes(path.read_text(encoding="utf-8")):
        _include_closure(_resolve_include(inc, path.parent), seen)
    return seen


def dialect_hash() -> str:
    """Cache key: the XML, what it includes, and the pymavlink version that generates it."""
    import pymavlink

    h = hashlib.sha256()
    h.update(getattr(pymavlink, "__version__", "unknown").encode())
    for p in _include_closure(XML_PATH):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()


def export_xml(out_dir) -> list:
    """Copy rocketalign.xml and every XML it includes (common.xml, standard.xml, ...) into
    ``out_dir`` side by side, so that mavgen - for any of its languages - finds the includes."""
    import shutil

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for p in _include_closure(XML_PATH):
        dst = out / p.name
        shutil.copyfile(p, dst)
        written.append(dst)
    return written


def cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "rocketalign" / "dialect"


def generate(out_py: Path) -> None:
    """Run pymavlink's mavgen on rocketalign.xml (MAVLink 2, Python) into ``out_py`` atomically."""
    from pymavlink.generator import mavgen, mavparse

    out_py = Path(out_py)
    out_py.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="rocketalign-mavgen-") as tmp:
        # mavgen resolves includes next to the XML: give it a copy whose includes are absolute
        text = XML_PATH.read_text(encoding="utf-8")
        for inc in _includes(text):
            text = text.replace(f"<include>{inc}</include>", f"<include>{_resolve_include(inc, XML_PATH.parent)}</include>")
        xml = Path(tmp) / f"{DIALECT_NAME}.xml"
        xml.write_text(text, encoding="utf-8")
        gen = Path(tmp) / f"{DIALECT_NAME}.py"
        opts = mavgen.Opts(str(gen), wire_protocol=mavparse.PROTOCOL_2_0, language="Python3", validate=False)
        chatter = io.StringIO()
        try:
            with contextlib.redirect_stdout(chatter), contextlib.redirect_stderr(chatter):
                ok = mavgen.mavgen(opts, [str(xml)])
        except SystemExit:
            ok = False
        if ok is False or not gen.exists():
            raise RuntimeError(f"mavgen failed on {XML_PATH}:\n{chatter.getvalue()[-2000:]}")
        fd, part = tempfile.mkstemp(dir=out_py.parent, prefix=out_py.name, suffix=".part")
        with os.fdopen(fd, "wb") as f:
            f.write(gen.read_bytes())
        os.replace(part, out_py)  # concurrent first uses race harmlessly: same content
    prune(out_py.parent, keep=out_py)


#: a cached module no process has loaded for this long is removed (an older XML or pymavlink).
#: Never at once: two installations with different XML (two checkouts, a venv per branch) share
#: the cache, and deleting the other's module made each regenerate it, or fail mid-import.
PRUNE_AFTER_S = 30 * 86400.0


def prune(directory: Path, keep: Path, now: Optional[float] = None) -> list:
    """Remove dialect modules in ``directory`` unused for PRUNE_AFTER_S (``load`` touches the
    one it uses); returns the paths removed."""
    now = time.time() if now is None else now
    gone = []
    for old in Path(directory).glob(f"{DIALECT_NAME}_*.py"):
        try:
            if old != keep and now - old.stat().st_mtime > PRUNE_AFTER_S:
                old.unlink()
                gone.append(old)
        except OSError:
            pass
    return gone


def module_path() -> Path:
    import pymavlink

    ver = re.sub(r"[^0-9A-Za-z.]", "_", getattr(pymavlink, "__version__", "unknown"))
    return cache_dir() / f"{DIALECT_NAME}_{dialect_hash()[:16]}_pymavlink{ver}.py"


def load():
    """The generated dialect module (generated on first use, then imported from the cache)."""
    global _module
    if _module is not None:
        return _module
    with _lock:
        if _module is not None:
            return _module
        path = module_path()
        if not path.exists():
            try:
                generate(path)
            except OSError:
                # read-only home: generate into a private temporary cache instead
                path = Path(tempfile.gettempdir()) / f"rocketalign-{os.getuid()}" / path.name
                if not path.exists():
                    generate(path)
        try:
            os.utime(path)  # in use: not pruned (prune)
        except OSError:
            pass
        name = "rocketalign_mavlink_" + re.sub(r"\W", "_", path.stem)
        spec = importlib.util.spec_from_file_location(name, path)
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod
        spec.loader.exec_module(mod)
        if not hasattr(mod, f"MAVLink_{DRIFT_ESTIMATE.lower()}_message"):
            raise RuntimeError(f"{path} is not a rocketalign dialect module; delete it to regenerate")
        _module = mod
        return mod


def new_mavlink(system_id: int = 0, component_id: int = 0):
    """A MAVLink protocol object (parser and packer) of the dialect, robust parsing on."""
    ml = load()
    m = ml.MAVLink(None, system_id, component_id)
    m.robust_parsing = True
    return m


def message_id(name: str) -> int:
    """Message id of a message name of the dialect (``KeyError`` if unknown)."""
    return getattr(load(), f"MAVLINK_MSG_ID_{name.upper()}")


def message_name(msg_id: int):
    cls = load().mavlink_map.get(int(msg_id))
    return None if cls is None else cls.msgname


def library_hash8() -> bytes:
    """8 bytes identifying this dialect build (PROTOCOL_VERSION.library_version_hash)."""
    return bytes.fromhex(dialect_hash()[:16])
