"""``rocketalign logdump FILE.tlog``: mavlogdump for our dialect (ROCKETALIGN_* by name)."""

from __future__ import annotations

import csv
import json
import sys


def register(sub):
    p = sub.add_parser("logdump", help="print the messages of a tlog, our dialect decoded (mavlogdump's options)",
                       description="Print the MAVLink messages of a tlog decoded with the rocketalign dialect, "
                                   "with pymavlink mavlogdump.py's everyday options and output formats.")
    p.add_argument("log", metavar="FILE.tlog")
    p.add_argument("--types", metavar="T1,T2", help="message types to show, comma separated, wildcards (ROCKETALIGN_*)")
    p.add_argument("--nottypes", metavar="T1,T2", help="message types not to show (wildcards)")
    p.add_argument("--condition", metavar="EXPR",
                   help="show a message only while EXPR holds, pymavlink syntax over the latest message of each type, "
                        "e.g. 'ROCKETALIGN_ALIGN_STATUS.phase >= 3'")
    p.add_argument("--format", choices=("standard", "csv", "json"), default="standard",
                   help="standard (mavlogdump's lines), csv (needs --types; one column per field and array element) "
                        "or json (one object per line: meta and data)")
    p.add_argument("--csv-sep", "--csv_sep", dest="csv_sep", default=",", help="CSV delimiter ('tab' for a tab)")
    p.add_argument("--source-system", type=int, metavar="ID", help="only messages from this system id")
    p.add_argument("--source-component", type=int, metavar="ID", help="only messages from this component id")
    p.add_argument("--show-source", action="store_true", help="show each message's system and component id")
    p.add_argument("--show-types", action="store_true", help="list the message types in the log with their counts")
    p.add_argument("-o", "--output", metavar="OUT.tlog", help="also write the selected messages to a new tlog")
    p.add_argument("-q", "--quiet", action="store_true", help="do not print the messages (with -o or --show-types)")
    p.set_defaults(func=cmd_logdump)


def cmd_logdump(args):
    from ...gateway.logs.logdump import CsvColumns, MessageFilter, TlogMessages, dialect_types, json_record, text_line, type_patterns

    if args.format == "csv" and not args.types:
        raise ValueError("--format csv needs --types (the columns come from the message types)")
    sel = MessageFilter(args.types, args.nottypes, args.condition, args.source_system, args.source_component)
    out = sys.stdout
    writer = columns = None
    if args.format == "csv" and not args.quiet:
        columns = CsvColumns(dialect_types(type_patterns(args.types)))
        writer = csv.writer(out, delimiter="\t" if args.csv_sep == "tab" else args.csv_sep, lineterminator="\n")
        writer.writerow(columns.header)
    tlog_out = None
    if args.output:
        from ...gateway.logs.tlog import TlogWriter

        tlog_out = TlogWriter(args.output)
    log = TlogMessages(args.log)
    counts: dict = {}
    try:
        for t, m in log:
            name = m.get_type()
            counts[name] = counts.get(name, 0) + 1
            if not sel(m):
                continue
            if tlog_out is not None:
                tlog_out.write(m.get_msgbuf(), t)
            if args.quiet or args.show_types:
                continue
            if writer is not None:
                row = columns.row(t, m)
                if row is not None:
                    writer.writerow(row)
            elif args.format == "json":
                out.write(json.dumps(json_record(t, m, args.show_source), allow_nan=False) + "\n")
            else:
                out.write(text_line(t, m, args.show_source) + "\n")
    except BrokenPipeError:  # `rocketalign logdump x.tlog | head`
        sys.stderr.close()
        return 0
    finally:
        if tlog_out is not None:
            tlog_out.close()
    if args.show_types:
        for name, n in sorted(counts.items()):
            out.write(f"{name:32s} {n}\n")
    damage = log.damage()
    if damage:
        print("logdump: not shown: " + ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in damage.items()), file=sys.stderr)
    return 0
