"""Regenerate ``sim/wire/dialect/quadpayload.py`` from ``quadpayload.xml`` with pymavlink's mavgen.

Usage::

    .venv/bin/python -m quadpayload.sim.wire.dialect.generate            # rewrite the shipped
    module .venv/bin/python -m quadpayload.sim.wire.dialect.generate OUT.py     # write elsewhere
    (the test does this)

``quadpayload.xml`` includes ``common.xml``; the included files are taken from the installed
pymavlink (``pymavlink/dialects/v20``), so the dialect carries exactly the common messages the
clients' pymavlink decodes.
"""

from __future__ import annotations

import contextlib
import io
import shutil
import sys
import tempfile
from pathlib import Path

XML_PATH = Path(__file__).with_name("quadpayload.xml")
MODULE_PATH = Path(__file__).with_name("quadpayload.py")
#: Files quadpayload.xml includes, directly or through common.xml.
INCLUDED = ("common.xml", "standard.xml", "minimal.xml")


def pymavlink_definitions_dir() -> Path:
    """Directory of the XML definitions shipped with the installed pymavlink (MAVLink 2)."""
    import pymavlink

    return Path(pymavlink.__file__).parent / "dialects" / "v20"


def generate(output: str | Path) -> Path:
    """Run mavgen (Python, wire protocol 2.0) on ``quadpayload.xml``; write ``output``.

    Returns
    -------
    Path
        The written module.

    Raises
    ------
    RuntimeError
        If mavgen reports a failure (e.g. a duplicate message id).
    """
    from pymavlink.generator import mavgen

    output = Path(output)
    with tempfile.TemporaryDirectory(prefix="qp-dialect-") as tmp:
        src = pymavlink_definitions_dir()
        for name in INCLUDED:
            shutil.copyfile(src / name, Path(tmp) / name)
        xml = Path(tmp) / XML_PATH.name
        shutil.copyfile(XML_PATH, xml)
        opts = mavgen.Opts(
            str(Path(tmp) / "quadpayload"), wire_protocol="2.0", language="Python", validate=True
        )
        chatter = io.StringIO()  # mavgen prints its progress; keep it for the error message
        with contextlib.redirect_stdout(chatter):
            ok = mavgen.mavgen(opts, [str(xml)])
        generated = Path(tmp) / "quadpayload.py"
        if ok is False or not generated.exists():
            raise RuntimeError(f"mavgen failed on {XML_PATH}:\n{chatter.getvalue()}")
        shutil.copyfile(generated, output)
    return output


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    out = generate(args[0] if args else MODULE_PATH)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
