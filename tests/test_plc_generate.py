"""Generated PLC sources: checked in and current, ST parses (blark), the SCL data block has the
layout's S7 offsets, and the generated ST itself behaves like the Python reference, scan by scan."""
from __future__ import annotations

import re
import struct

import pytest

import plc_scenarios
import st_interpreter
from flexsort_cli import flexsort
from foundation.config import load_config
from plc_logic.function_block import FBParams
from plc_logic.generate import FILES, GENERATED, OPENPLC_PROFILE, openplc, sources, st
from plc_logic.layout import Layout

CFG = load_config()
LAYOUT = Layout.from_config(CFG)
PARAMS = FBParams.from_config(CFG)


def test_checked_in_sources_are_what_the_generator_makes():
    profile = load_config(OPENPLC_PROFILE)
    made = dict(sources(LAYOUT, PARAMS))
    made[FILES["openplc"]] = openplc(Layout.from_config(profile), FBParams.from_config(profile))
    for name, text in made.items():
        path = GENERATED / name
        assert path.read_text(encoding="utf-8") == text, \
            f"{path} drifted from the generator: run `python -m plc_logic.generate`"
        assert text.isascii(), f"{name}: non-ASCII characters (TIA / CODESYS imports)"
        # a FOR loop over a one-value range (a capacity of 1) runs zero times in Beremiz' matiec
        assert not re.search(r"\bFOR\b", text), f"{name}: a FOR loop (generate WHILE loops)"
        assert not re.search(r"^[^(]*(?<!:)//", text, re.M) or name == FILES["scl"], \
            f"{name}: a // comment (edition 3 only)"


def test_export_writes_sources_for_the_given_configuration(tmp_path):
    proc = flexsort("plc", "export", "--lang", "st", "--out", tmp_path / "src", "--set", "belt.lanes=6")
    assert proc.returncode == 0, proc.stderr
    text = (tmp_path / "src" / FILES["st"]).read_text()
    lay6 = Layout.from_config(CFG.with_values({"belt.lanes": 6}))
    assert text == st(lay6, FBParams.from_config(CFG.with_values({"belt.lanes": 6})))
    assert "FS_ValveWords : ARRAY[0..5] OF DWORD" in text and not (tmp_path / "src" / FILES["scl"]).exists()
    proc = flexsort("plc", "export", "--out", tmp_path / "both")
    assert proc.returncode == 0 and sorted(p.name for p in (tmp_path / "both").iterdir()) == [FILES["scl"], FILES["st"]]


@pytest.fixture(scope="module")
def parsed_default_st():
    return st_interpreter.parse((GENERATED / FILES["st"]).read_text())


def test_checked_in_st_parses_with_blark(parsed_default_st):
    names = [str(getattr(i, "name", getattr(getattr(i, "declaration", None), "name", ""))) for i in
             parsed_default_st.items]
    assert names == ["None", "None", "FS_DW", "FS_Log", "FS_Sorter"] or names[2:] == ["FS_DW", "FS_Log", "FS_Sorter"]


def _scl_struct(text: str, header: str) -> list[tuple[str, str]]:
    body = text.split(header, 1)[1].split("END_STRUCT;", 1)[0]
    return re.findall(r"^\s+(\w+) : ([^;:=]+?)(?: := [^;]+)?;", body, re.M)


def camel(n: str) -> str:
    return "".join(p.capitalize() for p in n.split("_"))


def test_scl_data_block_offsets_are_the_layout_offsets():
    """Recompute S7 standard-access offsets from the SCL declarations alone."""
    text = (GENERATED / FILES["scl"]).read_text()
    assert "{ S7_Optimized_Access := 'FALSE' }" in text.split('DATA_BLOCK "FS_Data"', 1)[1][:60]
    size = {"WORD": 2, "UINT": 2, "INT": 2, "DWORD": 4, "DINT": 4, "UDINT": 4}
    for name, off in re.findall(r"^\s+(\w+) : [^;]+;\s*// \+(\d+) ", text.split('DATA_BLOCK "FS_Data"', 1)[1], re.M):
        want = LAYOUT.field(next(f.name for f in LAYOUT.header if camel(f.name) == name)).offset \
            if name not in ("Valves", "Ring", "FireLog", "PendingTable") else None
        assert want is None or int(off) == want, f"{name}: the comment says +{off}, the layout {want}"

    def layout_of(members):
        off, out = 0, {}
        for name, t in members:
            m = re.fullmatch(r'Array\[0\.\.(\d+)\] of (.+)', t)
            if m:
                elem = udts.get(m.group(2).strip('"'))
                stride = elem[1] if elem else size[m.group(2)]
                off += off & 1
                out[name] = (off, stride, int(m.group(1)) + 1, elem)
                off += stride * (int(m.group(1)) + 1)
            else:
                off += off & 1
                out[name] = (off, size[t])
                off += size[t]
        return out, off + (off & 1)

    udts = {}
    for udt in ("FS_PlanEntry", "FS_FireRecord", "FS_Slot"):
        udts[udt] = layout_of(_scl_struct(text, f'TYPE "{udt}"'))
    db, total = layout_of(_scl_struct(text, 'DATA_BLOCK "FS_Data"'))
    assert total == LAYOUT.size
    doc = LAYOUT.to_json()
    for f in doc["fields"]:
        assert db[camel(f["name"])] == (f["offset"], f["size"]), f["name"]
    for key, region in (("Ring", "plan_ring"), ("FireLog", "fire_log"), ("PendingTable", "pending_table")):
        off, stride, count, (members, _) = db[key]
        r = doc[region]
        assert (off, stride, count) == (r["offset"], r["stride"], r["capacity"])
        assert {camel(f["name"]): f["offset"] for f in r["fields"]} == {k: v[0] for k, v in members.items()}
    assert db["Valves"][:3] == (doc["valves"]["offset"], 4, LAYOUT.lanes)
    inits = dict(re.findall(r"^\s+(\w+) : \w+ := (16#[0-9A-F]+|\d+);", text.split('DATA_BLOCK', 1)[1], re.M))
    for name, value in LAYOUT.identity().items():
        assert int(inits[camel(name)].replace("16#", "0x"), 0) == value, name


# --- the generated ST, executed, against the Python reference --------------------------------------
SMALL = CFG.with_values({"belt.lanes": 2, "plc.ring_capacity": 6, "plc.fire_log_capacity": 10,
                         "plc.pending_capacity": 4, "plc.watchdog_s": 0.02, "plc.heartbeat_s": 0.005,
                         "plc.max_duration_s": 0.006, "plc.scan_s": 0.001})


@pytest.fixture(scope="module")
def small_st():
    layout = Layout.from_config(SMALL)
    return layout, st_interpreter.Program(st_interpreter.parse(st(layout, FBParams.from_config(SMALL))))


@pytest.mark.parametrize("seed", range(3))
def test_generated_st_matches_the_reference_scan_by_scan(small_st, seed):
    """The random traffic of tests/plc_scenarios.py, through blark's parse tree: after every scan
    the ST's register image equals the reference's image (the compiled ST: test_plc_matiec.py)."""
    layout, program = small_st
    inst = [None]

    def run(image: bytearray, now: int, enc: int, restart: bool) -> plc_scenarios.Scan:
        if restart:
            inst[0] = st_interpreter.BlockInstance(program, "FS_Sorter")
        regs = list(struct.unpack(f">{len(image) // 2}H", image))
        out = inst[0](Encoder=enc, NowUs=now, Regs=regs)
        return plc_scenarios.Scan(struct.pack(f">{len(regs)}H", *regs), out["valves"], out["tripped"])

    h = plc_scenarios.compare(layout, FBParams.from_config(SMALL), run, seed, 200)
    assert h["executed"] and h["fire_index"], h  # the traffic did exercise the FB
