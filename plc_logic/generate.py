"""PLC sources from the layout: Siemens SCL (TIA Portal external source) and IEC 61131-3 ST.

`python -m plc_logic.generate` rewrites the checked-in plc_logic/generated/ from config/line.toml
(and the OpenPLC program from config/profiles/openplc.toml);
`flexsort plc export --lang scl|st|openplc --out DIR` writes them for any configuration.
"""
from __future__ import annotations

import re
import sys
from collections.abc import Sequence
from pathlib import Path
from string import Template
from typing import Any

from foundation.errors import ConfigError
from plc_logic import fb_template as T
from plc_logic.function_block import FBParams
from plc_logic.layout import (FIRE_RECORD, FLAG, MAGIC, PLAN_ENTRY, PLC, SLOT, STATUS_BIT, VERSION, Layout,
                              Struct, s7_size)

GENERATED = Path(__file__).resolve().parent / "generated"
FILES = {"scl": "flexsort.scl", "st": "flexsort.st", "openplc": "flexsort_openplc.st"}
DB, FB, LOG = "FS_Data", "FS_Sorter", "FS_Log"
UDT = {PLAN_ENTRY.name: "FS_PlanEntry", FIRE_RECORD.name: "FS_FireRecord", SLOT.name: "FS_Slot"}


def camel(name: str) -> str:
    return "".join(p[:1].upper() + p[1:] for p in name.split("_"))


def constants(layout: Layout) -> dict[str, str]:
    nf = FLAG["not_fired"]
    return {
        "MAGIC": f"{MAGIC:08X}", "VERSION": str(VERSION), "HASH": f"{layout.layout_hash:08X}",
        "LANES": str(layout.lanes), "LANES_MAX": str(layout.lanes - 1),
        "RING_CAP": str(layout.ring_capacity), "LOG_CAP": str(layout.fire_log_capacity),
        "PEND_CAP": str(layout.pending_capacity), "PEND_MAX": str(layout.pending_capacity - 1),
        "F_WATCHDOG": f"16#{FLAG['watchdog']:04X}", "F_CLAMPED": f"16#{FLAG['clamped']:04X}",
        "F_LATE": f"16#{FLAG['late'] | nf:04X}", "F_SKIP": f"16#{FLAG['watchdog'] | nf:04X}",
        "F_INVALID": f"16#{FLAG['invalid'] | nf:04X}", "F_RESTART": f"16#{FLAG['restart']:04X}",
        "F_RESTART_SKIP": f"16#{FLAG['restart'] | nf:04X}",
        "S_TRIPPED": f"16#{STATUS_BIT['tripped']:04X}", "S_PENDING_FULL": f"16#{STATUS_BIT['pending_full']:04X}",
        "S_RING_ERROR": f"16#{STATUS_BIT['ring_error']:04X}",
    }


_ASSIGN = re.compile(r"^(\s*)(@\w+(?:\[[^\]]+\])?(?:\.\w+)?)\s*:=\s*(.*);$")
_REF = re.compile(r"@(\w+)(?:\[([^\]]+)\])?(?:\.(\w+))?")
_CALL = re.compile(r"^(\s*)CALL Log\((.*)\);$")
_BASE = re.compile(r"^(\s*)BASE @(\w+)\[#(\w+)\];$")


class _Lang:
    """Turns template lines into one language."""

    def __init__(self, layout: Layout):
        self.layout = layout
        self.arrays = {"ring": (layout.ring, PLAN_ENTRY), "log": (layout.fire_log, FIRE_RECORD),
                       "slot": (layout.pending_table, SLOT), "valves": (layout.valves, None)}

    def translate(self, text: str) -> str:
        out = []
        for line in text.splitlines():
            if b := _BASE.match(line):
                base = self.base(b.group(1), b.group(2), b.group(3))
                if base is not None:
                    out.append(base)
                continue
            m = _CALL.match(line)
            if m:
                line = self.call(m.group(1), self.expr(m.group(2)))
            elif m := _ASSIGN.match(line):
                line = m.group(1) + self.write(_REF.fullmatch(m.group(2)), self.expr(m.group(3)))
            else:
                line = self.expr(line)
            out.append(self.locals(line))
        return "\n".join(out) + "\n"

    def expr(self, text: str) -> str:
        return _REF.sub(lambda m: self.read(m), text)

    def locals(self, text: str) -> str:
        return text

    def base(self, indent: str, array: str, index: str) -> str | None:
        """The statement that keeps the first register of @array[#index] (None: not needed)."""
        return None

    def read(self, m: re.Match[str]) -> str:
        raise NotImplementedError

    def write(self, m: re.Match[str] | None, value: str) -> str:
        raise NotImplementedError

    def call(self, indent: str, args: str) -> str:
        raise NotImplementedError


class _SCL(_Lang):
    def sym(self, m: re.Match[str] | None) -> str:
        assert m is not None
        name, index, member = m.group(1), m.group(2), m.group(3)
        if index is None:
            return f'"{DB}".{camel(name)}'
        arr = {"ring": "Ring", "log": "FireLog", "slot": "PendingTable", "valves": "Valves"}[name]
        return f'"{DB}".{arr}[{index}]' + (f".{camel(member)}" if member else "")

    def read(self, m: re.Match[str]) -> str:
        return self.sym(m)

    def write(self, m: re.Match[str] | None, value: str) -> str:
        return f"{self.sym(m)} := {value};"

    def call(self, indent: str, args: str) -> str:
        return f'{indent}"{LOG}"({args});'


# ST names of the arrays and of their element fields (README "Named offsets in the ST").
# locals holding an element's first register: slot_i = FS_PENDING_TABLE + i * FS_PENDING_TABLE_STRIDE
ST_BASE = {"ring": "entry_", "log": "rec_", "slot": "slot_"}
ST_ARRAY = {"ring": ("FS_PLAN_RING", "FS_ENTRY_"), "log": ("FS_FIRE_LOG", "FS_REC_"),
            "slot": ("FS_PENDING_TABLE", "FS_SLOT_"), "valves": ("FS_VALVES", "")}


def st_constants(layout: Layout) -> list[tuple[str, int, str]]:
    """(name, register offset, doc) of every field of the layout, as the ST names them."""
    out = [(f"FS_{f.name.upper()}", f.offset // 2, f"{f.type} {f.owner}: {f.doc}") for f in layout.header]
    for key, (array, struct) in _Lang(layout).arrays.items():
        name, member = ST_ARRAY[key]
        out.append((name, array.offset // 2, f"{array.name}[0], {array.count} x {array.stride // 2} registers"))
        out.append((f"{name}_STRIDE", array.stride // 2, f"registers per {array.name} element"))
        if struct is not None:
            out += [(f"{member}{f.name.upper()}", f.offset // 2, f"{f.type}: {f.doc}") for f in struct.fields]
    return out


class _ST(_Lang):
    def locals(self, text: str) -> str:
        return re.sub(r"(?<![0-9])#(?=[A-Za-z_])", "", text)

    def base(self, indent: str, array: str, index: str) -> str | None:
        name = ST_ARRAY[array][0]
        return self.locals(f"{indent}#{ST_BASE[array]}{index} := {name} + #{index} * {name}_STRIDE;")

    def word(self, m: re.Match[str] | None) -> tuple[str, str]:
        """(register expression in named offsets, S7 type) of a reference."""
        assert m is not None
        name, index, member = m.group(1), m.group(2), m.group(3)
        if index is None:
            return f"FS_{name.upper()}", self.layout.field(name).type
        array, struct = self.arrays[name]
        base, prefix = ST_ARRAY[name]
        local = re.fullmatch(r"#(\w+)", index)
        w = f"#{ST_BASE[name]}{local.group(1)}" if local and name in ST_BASE else f"{base} + {index} * {base}_STRIDE"
        if struct is None:
            assert isinstance(array.element, str)
            return w, array.element
        assert member is not None
        return f"{w} + {prefix}{member.upper()}", struct.field(member).type

    def read(self, m: re.Match[str]) -> str:
        w, t = self.word(m)
        if s7_size(t) == 2:
            return f"Regs[{w}]" if t == "WORD" else f"WORD_TO_{t}(Regs[{w}])"
        get = f"FS_DW(Regs[{w}], Regs[{w} + 1])"
        return get if t == "DWORD" else f"DWORD_TO_{t}({get})"

    def write(self, m: re.Match[str] | None, value: str) -> str:
        w, t = self.word(m)
        if s7_size(t) == 2:
            return f"Regs[{w}] := {value};" if t == "WORD" else f"Regs[{w}] := {t}_TO_WORD({value});"
        v = value if t == "DWORD" else f"{t}_TO_DWORD({value})"
        return (f"#dw := {v}; Regs[{w}] := DWORD_TO_WORD(SHR(#dw, 16)); "
                f"Regs[{w} + 1] := DWORD_TO_WORD(#dw AND 16#FFFF);")

    def call(self, indent: str, args: str) -> str:
        return f"{indent}ok := {LOG}({args}, Regs := Regs);"


def _decl(rows: Sequence[tuple[Any, ...]], indent: str = "    ", st: bool = False) -> str:
    lines = []
    for name, type_name, *rest in rows:
        doc = rest[0] if rest else ""
        init = f" := {rest[1]}" if len(rest) > 1 and rest[1] is not None else ""
        note = (f" (* {doc} *)" if st else f" // {doc}") if doc else ""
        lines.append(f"{indent}{name} : {type_name}{init};{note}")
    return "\n".join(lines)


def _struct_rows(s: Struct) -> list[tuple]:
    return [(camel(f.name), f.type, f.doc) for f in s.fields]


def _indent(text: str, n: int) -> str:
    pad = " " * n
    return "".join(pad + line + "\n" if line else "\n" for line in text.splitlines())


def _header_comment(layout: Layout, lang: str) -> str:
    lines = [
        f"flexsort PLC interface, generated by plc_logic.generate: do not edit. Layout version {VERSION},",
        f"hash 16#{layout.layout_hash:08X}, {layout.size} bytes, big-endian; `flexsort plc layout --json`",
        "lists every field. The host writes only the plan ring, write_index and host_heartbeat.",
        "Encoder, clock and index arithmetic relies on two's-complement wrap-around (DINT/UDINT).",
    ]
    if lang == "scl":
        lines += [
            f'Import as an external source (TIA Portal); give "{DB}" the DB number of the s7:// URL',
            "(plc.db_number) and keep it standard access (not optimized). Call \"FS_Sorter\" once per",
            "cycle (OB1 or a cyclic OB at plc.scan_s) with Encoder from the high-speed counter and NowUs",
            "from a microsecond clock; wire Valves[k] (bit j = port j of lane k) to the outputs.",
            f'Keep "{DB}" retentive (it holds the pending table) and the instance of "{FB}" not: its first',
            'scan after every start closes out what the table held (README "Restart semantics").',
        ]
    else:
        lines += [
            "IEC 61131-3 edition 2 (compiles with matiec's iec2c). Regs is the Modbus holding-register",
            "image (register base + k = Regs[k], high byte first), e.g. the register array of the Modbus",
            "TCP/RTU server of the runtime; FS_* constants name every field's register offset. Call",
            "FS_Sorter once per cycle with Encoder from the high-speed counter and NowUs from a",
            "microsecond clock; wire Valves[k] (bit j = port j of lane k) to the outputs.",
        ]
    if lang == "scl":
        return "".join(f"// {line}\n" for line in lines)
    return "(*\n" + "".join(f"   {line}\n" for line in lines) + "*)\n"


def _scl_offset_note(offset: int, doc: str) -> str:
    return f"+{offset} {doc}"


def scl(layout: Layout, params: FBParams) -> str:
    """The TIA Portal external source: UDTs, the standard-access global DB, the log FC, the FB.
    Every field is accessed by its symbol; each declaration's comment gives its byte offset."""
    consts = constants(layout)
    lang = _SCL(layout)
    out = [_header_comment(layout, "scl")]
    for s in (PLAN_ENTRY, FIRE_RECORD, SLOT):
        members = [(camel(f.name), f.type, _scl_offset_note(f.offset, f.doc)) for f in s.fields]
        out.append(f'TYPE "{UDT[s.name]}"\nVERSION : 0.1\n   STRUCT\n'
                   f'{_decl(members, "      ")}\n   END_STRUCT;\n\nEND_TYPE\n\n')
    ident = layout.identity()
    rows: list[tuple[str, str, str] | tuple[str, str, str, str | None]] = []
    for f in layout.header:
        v = ident.get(f.name)
        init = None if v is None else (f"16#{v:08X}" if f.type == "DWORD" else str(v))
        rows.append((camel(f.name), f.type, _scl_offset_note(f.offset, f"{f.owner}: {f.doc}"), init))
    lay = layout
    rows += [("Valves", f"Array[0..{lay.lanes - 1}] of DWORD",
              _scl_offset_note(lay.valves.offset, "plc: valve outputs per lane")),
             ("Ring", f'Array[0..{lay.ring_capacity - 1}] of "{UDT[PLAN_ENTRY.name]}"',
              _scl_offset_note(lay.ring.offset, "host: plan ring")),
             ("FireLog", f'Array[0..{lay.fire_log_capacity - 1}] of "{UDT[FIRE_RECORD.name]}"',
              _scl_offset_note(lay.fire_log.offset, "plc: fire log")),
             ("PendingTable", f'Array[0..{lay.pending_capacity - 1}] of "{UDT[SLOT.name]}"',
              _scl_offset_note(lay.pending_table.offset, "plc: the FB's pending table"))]
    out.append(f'DATA_BLOCK "{DB}"\n{{ S7_Optimized_Access := \'FALSE\' }}\nVERSION : 0.1\n'
               f'   STRUCT\n{_decl(rows, "      ")}\n   END_STRUCT;\n\nBEGIN\n\nEND_DATA_BLOCK\n\n')
    body = Template(T.LOG_BODY).substitute(consts)
    out.append(f'FUNCTION "{LOG}" : Void\n{{ S7_Optimized_Access := \'TRUE\' }}\nVERSION : 0.1\n'
               f'   VAR_INPUT\n{_decl(T.LOG_INPUTS, "      ")}\n   END_VAR\n'
               f'   VAR_TEMP\n      k : DINT;\n   END_VAR\n\nBEGIN\n{_indent(lang.translate(body), 4)}'
               f'END_FUNCTION\n\n')
    out.append(_fb(layout, params, consts, lang, scl=True))
    return "".join(out)


def _used(text: str, table: list[tuple[str, int, str]]) -> list[tuple[str, int, str]]:
    names = set(re.findall(r"\bFS_[A-Z0-9_]+\b", text))
    return [row for row in table if row[0] in names]


def _st_constants(rows: list[tuple[str, int, str]]) -> str:
    return ("VAR CONSTANT (* register offsets of the layout's fields *)\n"
            + _decl([(n, "DINT", doc, v) for n, v, doc in rows], st=True) + "\nEND_VAR\n")


def _fb(layout: Layout, params: FBParams, consts: dict[str, str], lang: _Lang, scl: bool) -> str:
    ind = "      " if scl else "    "
    inputs = [(n, t, doc, None if attr is None else getattr(params, attr)) for n, t, doc, attr in T.FB_INPUTS]
    valves = f"Array[0..{layout.lanes - 1}] of DWORD" if scl else ST_VALVES
    outputs = [("Valves", valves, "valve outputs, bit j = port j of lane k"),
               ("Tripped", "BOOL", "watchdog tripped: all valves held off")]
    body = lang.translate(Template(T.FB_BODY).substitute(consts))
    head = f'FUNCTION_BLOCK "{FB}"\n{{ S7_Optimized_Access := \'TRUE\' }}\nVERSION : 0.1\n' if scl \
        else f"FUNCTION_BLOCK {FB}\n"
    sec = "   " if scl else ""
    temps = list(T.FB_TEMPS) + ([] if scl else [("dw", "DWORD"), ("ok", "BOOL"), ("slot_i", "DINT"),
                                                 ("slot_n", "DINT"), ("entry_j", "DINT")])
    parts = [head, f"{sec}VAR_INPUT\n{_decl(inputs, ind, not scl)}\n{sec}END_VAR\n"]
    if not scl:
        parts.append(f"VAR_IN_OUT\n{ind}Regs : {ST_REGS}; (* the data block as registers *)\nEND_VAR\n")
    parts += [f"{sec}VAR_OUTPUT\n{_decl(outputs, ind, not scl)}\n{sec}END_VAR\n",
              f"{sec}VAR\n{_decl(T.FB_STATICS, ind, not scl)}\n{sec}END_VAR\n",
              f"{sec}VAR_TEMP\n{_decl(temps, ind, not scl)}\n{sec}END_VAR\n"]
    if scl:
        parts.append(f"\nBEGIN\n{_indent(body, 4)}END_FUNCTION_BLOCK\n")
    else:
        parts.append(_st_constants(st_constants(layout)))
        parts.append(f"{body}END_FUNCTION_BLOCK\n")
    return "".join(parts)


ST_REGS, ST_VALVES = "FS_Regs", "FS_ValveWords"


def st(layout: Layout, params: FBParams) -> str:
    """IEC 61131-3 edition-2 ST over the holding-register image `Regs` (a named array type)."""
    consts = constants(layout)
    lang = _ST(layout)
    nregs = (layout.size + 1) // 2
    regs = f"VAR_IN_OUT\n    Regs : {ST_REGS};\nEND_VAR\n"
    out = [_header_comment(layout, "st")]
    out.append(f"TYPE\n    {ST_REGS} : ARRAY[0..{nregs - 1}] OF WORD; (* the data block as registers *)\nEND_TYPE\n\n"
               f"TYPE\n    {ST_VALVES} : ARRAY[0..{layout.lanes - 1}] OF DWORD; (* one valve word per lane *)\n"
               "END_TYPE\n\n")
    out.append("FUNCTION FS_DW : DWORD (* two registers, high word first, as one DWORD *)\n"
               "VAR_INPUT\n    Hi : WORD;\n    Lo : WORD;\nEND_VAR\n"
               "FS_DW := SHL(WORD_TO_DWORD(Hi), 16) OR WORD_TO_DWORD(Lo);\nEND_FUNCTION\n\n")
    body = lang.translate(Template(T.LOG_BODY).substitute(consts))
    out.append(f"FUNCTION {LOG} : BOOL\nVAR_INPUT\n{_decl(T.LOG_INPUTS, st=True)}\nEND_VAR\n{regs}"
               f"VAR\n    k : DINT;\n    rec_k : DINT;\n    dw : DWORD;\nEND_VAR\n"
               f"{_st_constants(_used(body, st_constants(layout)))}{body}{LOG} := TRUE;\nEND_FUNCTION\n\n")
    out.append(_fb(layout, params, consts, lang, scl=False))
    return "".join(out)


OPENPLC_WORDS = 1024  # %MW0..%MW1023, holding registers 1024..2047
OPENPLC_PROFILE = Path(__file__).resolve().parents[1] / "config" / "profiles" / "openplc.toml"


def _time_literal(us: int) -> str:
    """An edition-2 TIME literal (T#1ms, T#0.5ms): no `us` unit."""
    return f"T#{us / 1000:g}ms"


def openplc(layout: Layout, params: FBParams) -> str:
    """A whole OpenPLC v3 program: the ST library, a PROGRAM whose located words %MW0.. are the
    data block (copied into the FB's register array and the PLC-owned words back each scan),
    the encoder from %IW0 (high) / %IW1 (low) or simulated, lane k's valve word on %QW(2k)
    (high) / %QW(2k+1) (low), and the CONFIGURATION Config0 / RESOURCE Res0 / TASK at plc.scan_s."""
    nregs = (layout.size + 1) // 2
    if nregs > OPENPLC_WORDS:
        raise ConfigError(f"plc.ring_capacity: the data block is {nregs} registers, more than OpenPLC's "
                          f"{OPENPLC_WORDS} %MW words: use --config config/profiles/openplc.toml or lower "
                          "plc.ring_capacity, plc.fire_log_capacity, plc.pending_capacity")
    sim = params.sim_upulses_per_scan
    if sim >= 2 ** 32 - 10 ** 6:
        raise ConfigError("plc.simulate_encoder: more than 4000 pulses a scan cannot be simulated")
    plc_words = [w for a, b in layout.owned_ranges(PLC) for w in range(a // 2, (b + 1) // 2)]
    lines = [f"(* OpenPLC v3 program (README \"OpenPLC\"): the data block is %MW0..%MW{nregs - 1} = holding",
             f"   registers 1024..{1023 + nregs}; point the host at modbus+tcp://HOST:502?base=1024. *)",
             "PROGRAM flexsort_main",
             "VAR (* the data block, one located word each (matiec takes no located arrays) *)"]
    lines += [f"    Mw{k} AT %MW{k} : WORD;" for k in range(nregs)]
    lines += ["END_VAR", "VAR (* the belt encoder, a 32-bit count in two input words *)",
              "    EncoderHi AT %IW0 : WORD;", "    EncoderLo AT %IW1 : WORD;", "END_VAR",
              "VAR (* lane k's valve word: %QW(2k) ports 16..31, %QW(2k+1) ports 0..15 *)"]
    for k in range(layout.lanes):
        lines += [f"    Valves{k}Hi AT %QW{2 * k} : WORD;", f"    Valves{k}Lo AT %QW{2 * k + 1} : WORD;"]
    lines += ["END_VAR", "VAR",
              f"    Img : {ST_REGS};", f"    Sorter : {FB};",
              "    Clock : UDINT; (* us: the task interval counted every scan (OpenPLC's own clock) *)",
              "    Count : UDINT; (* simulated encoder count *)",
              "    Micro : UDINT; (* simulated encoder: micro-pulses not yet counted *)",
              "    Encoder : DINT;", "    V : DWORD;", "END_VAR",
              f"Clock := Clock + {params.scan_us};"]
    if sim:
        lines += [f"(* plc.simulate_encoder: belt.speed_mps * encoder.pulses_per_m = {sim} micro-pulses a scan *)",
                  f"Micro := Micro + {sim};", "Count := Count + Micro / 1000000;", "Micro := Micro MOD 1000000;",
                  "Encoder := UDINT_TO_DINT(Count);"]
    else:
        lines += ["Encoder := DWORD_TO_DINT(FS_DW(EncoderHi, EncoderLo));"]
    lines += [f"Img[{k}] := Mw{k};" for k in range(nregs)]
    lines += ["Sorter(Encoder := Encoder, NowUs := Clock, Regs := Img);"]
    lines += [f"Mw{k} := Img[{k}];" for k in plc_words]
    for k in range(layout.lanes):
        lines += [f"V := Sorter.Valves[{k}];", f"Valves{k}Hi := DWORD_TO_WORD(SHR(V, 16));",
                  f"Valves{k}Lo := DWORD_TO_WORD(V AND 16#FFFF);"]
    lines += ["END_PROGRAM", "", "CONFIGURATION Config0", "    RESOURCE Res0 ON PLC",
              f"        TASK task0(INTERVAL := {_time_literal(params.scan_us)}, PRIORITY := 0);",
              "        PROGRAM instance0 WITH task0 : flexsort_main;", "    END_RESOURCE", "END_CONFIGURATION", ""]
    return st(layout, params) + "\n" + "\n".join(lines)


LANGS = {"scl": scl, "st": st, "openplc": openplc}


def sources(layout: Layout, params: FBParams) -> dict[str, str]:
    """File name → text of the generated SCL and ST of one configuration."""
    return {FILES[lang]: LANGS[lang](layout, params) for lang in ("scl", "st")}


def write(out_dir: Path, layout: Layout, params: FBParams, langs: tuple[str, ...] = ("scl", "st")) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for lang in langs:
        path = out_dir / FILES[lang]
        path.write_text(LANGS[lang](layout, params), encoding="utf-8")
        written.append(path)
    return written


def main() -> int:
    from foundation.config import load_config

    cfg = load_config()
    paths = write(GENERATED, Layout.from_config(cfg), FBParams.from_config(cfg))
    cfg = load_config(OPENPLC_PROFILE)
    paths += write(GENERATED, Layout.from_config(cfg), FBParams.from_config(cfg), ("openplc",))
    for path in paths:
        print(path, file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
