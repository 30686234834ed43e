"""``rocketalign dialect``: the published MAVLink dialect for other tools (mavgen, MAVSDK, ...)."""

from __future__ import annotations


def register(sub):
    p = sub.add_parser("dialect", help="export the MAVLink dialect XML (with its includes) or its pymavlink module",
                       description="The rocketalign MAVLink dialect for your own tools: the XML with the files it "
                                   "includes (for mavgen in any language, MAVSDK's load_custom_xml, ...) or the "
                                   "Python module pymavlink's mavgen makes of it.")
    p.add_argument("--xml", metavar="DIR", help="write rocketalign.xml and the XML it includes into DIR")
    p.add_argument("--python", metavar="OUT.py", help="generate the pymavlink (Python 3, MAVLink 2) module")
    p.add_argument("--path", action="store_true", help="print where the installed rocketalign.xml is")
    p.set_defaults(func=cmd_dialect)


def cmd_dialect(args):
    from ...gateway.mavlink import dialect

    if not (args.xml or args.python or args.path):
        args.path = True
    if args.path:
        print(dialect.XML_PATH)
    if args.xml:
        for f in dialect.export_xml(args.xml):
            print(f)
    if args.python:
        dialect.generate(args.python)
        print(args.python)
    return 0
