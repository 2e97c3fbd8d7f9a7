"""Generated PLC sources: checked in and current, ST parses (blark), the SCL data block has the
layout's S7 offsets, and the generated ST itself behaves like the Python reference, scan by scan."""
from __future__ import annotations

import random
import re
import struct

import pytest

import st_interpreter
from flexsort_cli import flexsort
from foundation.config import load_config
from plc_logic.codec import Codec, PlanEntry
from plc_logic.function_block import FBParams, FunctionBlock
from plc_logic.generate import FILES, GENERATED, scl, sources, st
from plc_logic.layout import FIRE_RECORD, PLAN_ENTRY, Layout

CFG = load_config()
LAYOUT = Layout.from_config(CFG)
PARAMS = FBParams.from_config(CFG)


def test_checked_in_sources_are_what_the_generator_makes():
    for name, text in sources(LAYOUT, PARAMS).items():
        path = GENERATED / name
        assert path.read_text(encoding="utf-8") == text, \
            f"{path} drifted from the generator: run `python -m plc_logic.generate`"
        assert text.isascii(), f"{name}: non-ASCII characters (TIA / CODESYS imports)"


def test_export_writes_sources_for_the_given_configuration(tmp_path):
    proc = flexsort("plc", "export", "--lang", "st", "--out", tmp_path / "src", "--set", "belt.lanes=6")
    assert proc.returncode == 0, proc.stderr
    text = (tmp_path / "src" / FILES["st"]).read_text()
    lay6 = Layout.from_config(CFG.with_values({"belt.lanes": 6}))
    assert text == st(lay6, FBParams.from_config(CFG.with_values({"belt.lanes": 6})))
    assert "Valves : ARRAY[0..5] OF DWORD" in text and not (tmp_path / "src" / FILES["scl"]).exists()
    proc = flexsort("plc", "export", "--out", tmp_path / "both")
    assert proc.returncode == 0 and sorted(p.name for p in (tmp_path / "both").iterdir()) == sorted(FILES.values())


@pytest.fixture(scope="module")
def parsed_default_st():
    return st_interpreter.parse((GENERATED / FILES["st"]).read_text())


def test_checked_in_st_parses_with_blark(parsed_default_st):
    names = [str(getattr(i, "name", getattr(getattr(i, "declaration", None), "name", ""))) for i in
             parsed_default_st.items]
    assert names == ["FS_Slot", "FS_Get32", "FS_Put32", "FS_Log", "FS_Sorter"]


def _scl_struct(text: str, header: str) -> list[tuple[str, str]]:
    body = text.split(header, 1)[1].split("END_STRUCT;", 1)[0]
    return re.findall(r"^\s+(\w+) : ([^;:=]+?)(?: := [^;]+)?;", body, re.M)


def test_scl_data_block_offsets_are_the_layout_offsets():
    """Recompute S7 standard-access offsets from the SCL declarations alone."""
    text = (GENERATED / FILES["scl"]).read_text()
    assert "{ S7_Optimized_Access := 'FALSE' }" in text.split('DATA_BLOCK "FS_Data"', 1)[1][:60]
    size = {"WORD": 2, "UINT": 2, "INT": 2, "DWORD": 4, "DINT": 4, "UDINT": 4}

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
    for udt in ("FS_PlanEntry", "FS_FireRecord"):
        udts[udt] = layout_of(_scl_struct(text, f'TYPE "{udt}"'))
    db, total = layout_of(_scl_struct(text, 'DATA_BLOCK "FS_Data"'))
    assert total == LAYOUT.size
    doc = LAYOUT.to_json()
    camel = lambda n: "".join(p.capitalize() for p in n.split("_"))  # noqa: E731
    for f in doc["fields"]:
        assert db[camel(f["name"])] == (f["offset"], f["size"]), f["name"]
    for key, region, struct_def in (("Ring", "plan_ring", PLAN_ENTRY), ("FireLog", "fire_log", FIRE_RECORD)):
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


def _regs(image: bytearray) -> list[int]:
    return list(struct.unpack(f">{len(image) // 2}H", image))


@pytest.mark.parametrize("seed", range(3))
def test_generated_st_matches_the_reference_scan_by_scan(small_st, seed):
    """Random traffic (due, late, clamped, invalid, overlapping, ring full, pending full, heartbeat
    gaps, encoder wrap): after every scan the ST's register image equals the reference's image."""
    layout, program = small_st
    rng = random.Random(seed)
    codec, params = Codec(layout), FBParams.from_config(SMALL)
    fb = FunctionBlock(layout, params)
    inst = st_interpreter.BlockInstance(program, "FS_Sorter")
    image = bytearray(layout.size)
    regs = _regs(image)
    enc, wi, hb, seq = 2 ** 31 - 150 - rng.randrange(100), 0, 0, 0
    for k in range(160):
        now = 4_294_900_000 + 1000 * k  # the µs clock wraps too
        enc += rng.choice([10, 14, 14, 20])
        if rng.random() < 0.7 and k < 120:
            hb += 1
            codec.set(image, "host_heartbeat", hb & 0xFFFFFFFF)
        if rng.random() < 0.3:
            ri = codec.get(image, "read_index")
            for _ in range(rng.randrange(1, 4)):
                if (wi - ri) % 2 ** 32 >= layout.ring_capacity:
                    break
                bad = rng.random() < 0.1
                tol = params.late_tolerance_pulses  # boundaries: due now, just late, just in time
                ahead = rng.choice([-tol - 1, -tol, -tol + 1, 0, 1]) if rng.random() < 0.3 else rng.randrange(-60, 120)
                e = PlanEntry(seq if not bad else seq + 7, rng.randrange(3 if bad else 2), enc + ahead,
                              rng.randrange(1, 2 ** 32) if rng.random() > 0.05 else 0,
                              rng.choice([1000, 3000, 5000, 9000]))
                off = layout.ring_offset(wi)
                image[off:off + layout.ring.stride] = codec.encode_entry(e)
                wi, seq = wi + 1, seq + 1
            codec.set(image, "write_index", wi & 0xFFFFFFFF)
        # the host's bytes into the ST's registers, then one scan of each
        for a, b in layout.owned_ranges("host"):
            regs[a // 2:b // 2] = _regs(image[a:b])
        fb.scan(image, now, enc)
        out = inst(Encoder=((enc + 2 ** 31) % 2 ** 32) - 2 ** 31, NowUs=now % 2 ** 32, Regs=regs)
        assert bytes(struct.pack(f">{len(regs)}H", *regs)) == bytes(image), f"scan {k}: images differ"
        assert out["valves"] == fb.outputs and out["tripped"] == fb.tripped
    h = codec.header(image)
    assert h["executed"] and h["fire_index"] and h["watchdog_trips"], h  # the traffic did exercise the FB
