"""The PLC algorithm, written once; plc_logic.generate turns it into SCL and ST.

Markup: `#name` a local of the block (SCL keeps the `#`, ST drops it); `@field` a header field of
the data block, `@ring[i].field`, `@log[i].field`, `@valves[i]` its arrays (SCL: symbolic access
to "FS_Data"; ST: big-endian registers of `Regs`); `CALL Log(...)` the fire-log function;
`$NAME` a constant of the layout. One statement per line. plc_logic.function_block is the
executable reference of exactly this text.
"""

LOG_BODY = """\
#k := UDINT_TO_DINT(@fire_index MOD $LOG_CAP);
@log[#k].seq := #Seq;
@log[#k].lane := #Lane;
@log[#k].flags := #Flags;
@log[#k].port_mask := #Mask;
@log[#k].fire_pulse := #FirePulse;
@log[#k].on_pulse := #OnPulse;
@log[#k].off_pulse := #OffPulse;
@log[#k].duration_us := #DurUs;
@fire_index := @fire_index + 1;
"""

# Log arguments of a pending-table slot #Slot[#i] with flags F, off pulse and duration.
_SLOT_LOG = ("CALL Log(Seq := #Slot[#i].Seq, Lane := #Slot[#i].Lane, Flags := #Slot[#i].Flags{flags}, "
             "Mask := #Slot[#i].PortMask, FirePulse := #Slot[#i].FirePulse, OnPulse := {on}, "
             "OffPulse := #Encoder, DurUs := {dur});")
CUT = _SLOT_LOG.format(flags=" OR $F_WATCHDOG", on="#Slot[#i].OnPulse", dur="#NowUs - #Slot[#i].OnUs")
CLOSE = _SLOT_LOG.format(flags="", on="#Slot[#i].OnPulse", dur="#NowUs - #Slot[#i].OnUs")
LATE = _SLOT_LOG.format(flags=" OR $F_LATE", on="#Encoder", dur="0")
SKIP = _SLOT_LOG.format(flags=" OR $F_SKIP", on="#Encoder", dur="0")

FB_BODY = f"""\
IF NOT #Started THEN
    @magic := 16#$MAGIC;
    @layout_version := $VERSION;
    @lanes := $LANES;
    @layout_hash := 16#$HASH;
    @ring_capacity := $RING_CAP;
    @fire_log_capacity := $LOG_CAP;
    @pending_capacity := $PEND_CAP;
    #LastHb := @host_heartbeat;
    #HbUs := #NowUs;
    #Tripped := TRUE;
    #Started := TRUE;
    FOR #i := 0 TO $PEND_MAX DO
        #Slot[#i].State := 0;
    END_FOR;
END_IF;
#status := 16#0001;
@plc_heartbeat := @plc_heartbeat + 1;
@encoder := #Encoder;
@clock_us := #NowUs;
@max_duration_us := #MaxDurationUs;
@late_tolerance_pulses := DINT_TO_UDINT(#LateTolPulses);
@watchdog_us := #WatchdogUs;
// 1. watchdog: the host heartbeat must change within WatchdogUs
#hb := @host_heartbeat;
IF #hb <> #LastHb THEN
    #LastHb := #hb;
    #HbUs := #NowUs;
    #Tripped := FALSE;
ELSIF NOT #Tripped AND #NowUs - #HbUs >= #WatchdogUs THEN
    #Tripped := TRUE;
    @watchdog_trips := @watchdog_trips + 1;
    FOR #i := 0 TO $PEND_MAX DO
        IF #Slot[#i].State = 2 THEN
            {CUT}
            #Slot[#i].State := 0;
        END_IF;
    END_FOR;
END_IF;
// 2. close every blow whose duration has elapsed
FOR #i := 0 TO $PEND_MAX DO
    IF #Slot[#i].State = 2 THEN
        IF #NowUs - #Slot[#i].OnUs >= #Slot[#i].DurationUs THEN
            {CLOSE}
            #Slot[#i].State := 0;
        END_IF;
    END_IF;
END_FOR;
// 3. take published entries into free pending slots, in ring order
#ri := @read_index;
#waiting := @write_index - #ri;
IF #waiting > $RING_CAP THEN
    #status := #status OR $S_RING_ERROR;
ELSE
    WHILE #waiting > 0 DO
        #n := -1;
        FOR #i := 0 TO $PEND_MAX DO
            IF #Slot[#i].State = 0 THEN
                #n := #i;
                EXIT;
            END_IF;
        END_FOR;
        IF #n < 0 THEN
            @overflow := @overflow + 1;
            #status := #status OR $S_PENDING_FULL;
            EXIT;
        END_IF;
        #j := UDINT_TO_DINT(#ri MOD $RING_CAP);
        #seq := @ring[#j].seq;
        #lane := @ring[#j].lane;
        #pulse := @ring[#j].fire_pulse;
        #mask := @ring[#j].port_mask;
        #dur := @ring[#j].duration_us;
        #bad := #seq <> #ri OR #lane >= $LANES OR #mask = 16#0 OR #dur = 0;
        #ri := #ri + 1;
        #waiting := #waiting - 1;
        @read_index := #ri;
        IF #bad THEN
            @rejected := @rejected + 1;
            CALL Log(Seq := #seq, Lane := #lane, Flags := $F_INVALID, Mask := #mask, FirePulse := #pulse, OnPulse := #Encoder, OffPulse := #Encoder, DurUs := 0);
        ELSE
            #Slot[#n].Flags := 0;
            IF #dur > #MaxDurationUs THEN
                #dur := #MaxDurationUs;
                #Slot[#n].Flags := $F_CLAMPED;
                @clamped := @clamped + 1;
            END_IF;
            #Slot[#n].State := 1;
            #Slot[#n].Seq := #seq;
            #Slot[#n].Lane := #lane;
            #Slot[#n].FirePulse := #pulse;
            #Slot[#n].PortMask := #mask;
            #Slot[#n].DurationUs := #dur;
        END_IF;
    END_WHILE;
END_IF;
// 4. open every due entry; skip it when late or while the watchdog is tripped
FOR #i := 0 TO $PEND_MAX DO
    IF #Slot[#i].State = 1 THEN
        #d := #Slot[#i].FirePulse - #Encoder;
        IF #d <= 0 THEN
            IF #d < -#LateTolPulses THEN
                @late := @late + 1;
                {LATE}
                #Slot[#i].State := 0;
            ELSIF #Tripped THEN
                {SKIP}
                #Slot[#i].State := 0;
            ELSE
                @executed := @executed + 1;
                #Slot[#i].State := 2;
                #Slot[#i].OnPulse := #Encoder;
                #Slot[#i].OnUs := #NowUs;
            END_IF;
        END_IF;
    END_IF;
END_FOR;
// 5. outputs: each lane's valves = OR of its blowing entries
FOR #i := 0 TO $LANES_MAX DO
    #Valves[#i] := 16#0;
END_FOR;
#n := 0;
#j := 0;
FOR #i := 0 TO $PEND_MAX DO
    IF #Slot[#i].State <> 0 THEN
        #n := #n + 1;
    END_IF;
    IF #Slot[#i].State = 2 THEN
        #j := #j + 1;
        #k := UINT_TO_DINT(#Slot[#i].Lane);
        #Valves[#k] := #Valves[#k] OR #Slot[#i].PortMask;
    END_IF;
END_FOR;
FOR #i := 0 TO $LANES_MAX DO
    @valves[#i] := #Valves[#i];
END_FOR;
IF #Tripped THEN
    #status := #status OR $S_TRIPPED;
END_IF;
@status := #status;
@pending := DINT_TO_UINT(#n);
@active := DINT_TO_UINT(#j);
"""

# (name, type, doc, initial value or None) of the FB interface; values from FBParams.
FB_INPUTS = [
    ("Encoder", "DINT", "belt encoder count (high-speed counter), signed 32-bit, wraps", None),
    ("NowUs", "UDINT", "free-running microsecond clock (wraps)", None),
    ("MaxDurationUs", "UDINT", "blows are clamped to this duration (us)", "max_duration_us"),
    ("LateTolPulses", "DINT", "an entry reached later than this after its pulse is skipped", "late_tolerance_pulses"),
    ("WatchdogUs", "UDINT", "valves off when the host heartbeat is unchanged this long (us)", "watchdog_us"),
]
FB_STATICS = [
    ("Started", "BOOL", "first scan done"),
    ("LastHb", "UDINT", "host heartbeat last seen"),
    ("HbUs", "UDINT", "clock when it last changed"),
]
FB_TEMPS = [
    ("i", "DINT"), ("j", "DINT"), ("k", "DINT"), ("n", "DINT"), ("d", "DINT"),
    ("ri", "UDINT"), ("waiting", "UDINT"), ("hb", "UDINT"), ("seq", "UDINT"), ("dur", "UDINT"),
    ("pulse", "DINT"), ("mask", "DWORD"), ("lane", "UINT"), ("status", "WORD"), ("bad", "BOOL"),
]
LOG_INPUTS = [
    ("Seq", "UDINT"), ("Lane", "UINT"), ("Flags", "WORD"), ("Mask", "DWORD"),
    ("FirePulse", "DINT"), ("OnPulse", "DINT"), ("OffPulse", "DINT"), ("DurUs", "UDINT"),
]
