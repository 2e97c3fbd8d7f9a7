"""The PLC algorithm, written once; plc_logic.generate turns it into SCL and ST.

Markup: `#name` a local of the block (SCL keeps the `#`, ST drops it); `@field` a header field of
the data block, `@ring[i].field`, `@log[i].field`, `@slot[i].field`, `@valves[i]` its arrays (SCL: symbolic access
to "FS_Data"; ST: big-endian registers of `Regs`); `CALL Log(...)` the fire-log function;
`$NAME` a constant of the layout; `(* *)` comments; `BASE @slot[#i];` after an index changes
(ST: the element's first register into a local, `slot_i`, that its field accesses add to;
SCL: nothing). One statement per line. plc_logic.function_block is the
executable reference of exactly this text.
"""

LOG_BODY = """\
#k := UDINT_TO_DINT(@fire_index MOD $LOG_CAP);
BASE @log[#k];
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

# Log arguments of pending-table slot @slot[#i] with flags F, on pulse and duration.
_SLOT_LOG = ("CALL Log(Seq := @slot[#i].seq, Lane := @slot[#i].lane, Flags := @slot[#i].flags{flags}, "
             "Mask := @slot[#i].port_mask, FirePulse := @slot[#i].fire_pulse, OnPulse := {on}, "
             "OffPulse := #Encoder, DurUs := {dur});")
CUT = _SLOT_LOG.format(flags=" OR $F_WATCHDOG", on="@slot[#i].on_pulse", dur="#NowUs - @slot[#i].on_us")
CLOSE = _SLOT_LOG.format(flags="", on="@slot[#i].on_pulse", dur="#NowUs - @slot[#i].on_us")
CANCEL = _SLOT_LOG.format(flags=" OR $F_SKIP", on="#Encoder", dur="0")
LATE = _SLOT_LOG.format(flags=" OR $F_LATE", on="#Encoder", dur="0")
RESTART_CUT = _SLOT_LOG.format(flags=" OR $F_RESTART", on="@slot[#i].on_pulse", dur="#t")
RESTART_SKIP = _SLOT_LOG.format(flags=" OR $F_RESTART_SKIP", on="#Encoder", dur="0")
RING_CANCEL = ("CALL Log(Seq := #ri, Lane := @ring[#j].lane, Flags := $F_SKIP, "
               "Mask := @ring[#j].port_mask, FirePulse := @ring[#j].fire_pulse, OnPulse := #Encoder, "
               "OffPulse := #Encoder, DurUs := 0);")

# Loops are WHILE loops: a FOR loop over a one-value range (a capacity of 1) is skipped by some
# compilers (README "OpenPLC").
FB_BODY = f"""\
IF NOT #Started THEN
    (* first scan of this instance: PLC start or FB restart (README "Restart semantics") *)
    @magic := 16#$MAGIC;
    @layout_version := $VERSION;
    @lanes := $LANES;
    @layout_hash := 16#$HASH;
    @ring_capacity := $RING_CAP;
    @fire_log_capacity := $LOG_CAP;
    @pending_capacity := $PEND_CAP;
    #t := @boot_epoch + 1;
    IF #t = 0 THEN
        #t := 1;
    END_IF;
    @boot_epoch := #t;
    #LastHb := @host_heartbeat;
    #HbUs := #NowUs;
    #Tripped := TRUE;
    #Accepted := @read_index;
    #LastWi := #Accepted;
    #Started := TRUE;
    #i := 0;
    WHILE #i < $PEND_CAP DO
        BASE @slot[#i];
        IF @slot[#i].state = 2 THEN
            #t := #NowUs - @slot[#i].on_us;
            IF #t > @slot[#i].duration_us THEN
                #t := @slot[#i].duration_us;
            END_IF;
            {RESTART_CUT}
            @slot[#i].state := 0;
        ELSIF @slot[#i].state <> 0 THEN
            {RESTART_SKIP}
            @slot[#i].state := 0;
        END_IF;
        #i := #i + 1;
    END_WHILE;
END_IF;
#status := 16#0001;
@plc_heartbeat := @plc_heartbeat + 1;
@encoder := #Encoder;
@clock_us := #NowUs;
@max_duration_us := #MaxDurationUs;
@late_tolerance_pulses := DINT_TO_UDINT(#LateTolPulses);
@watchdog_us := #WatchdogUs;
(* 1. write_index: never backwards (a stale write is ignored and counted), never past the ring *)
#wi := @write_index;
IF #wi <> #Accepted THEN
    IF UDINT_TO_DINT(#wi - #Accepted) < 0 THEN
        IF #wi <> #LastWi THEN
            @stale_writes := @stale_writes + 1;
        END_IF;
    ELSIF #wi - @read_index > $RING_CAP THEN
        #status := #status OR $S_RING_ERROR;
    ELSE
        #Accepted := #wi;
    END_IF;
END_IF;
#LastWi := #wi;
(* 2. watchdog: the host heartbeat must change within WatchdogUs; a trip cancels all the host planned *)
#hb := @host_heartbeat;
IF #hb <> #LastHb THEN
    #LastHb := #hb;
    #HbUs := #NowUs;
    #Tripped := FALSE;
ELSIF NOT #Tripped AND #NowUs - #HbUs >= #WatchdogUs THEN
    #Tripped := TRUE;
    @watchdog_trips := @watchdog_trips + 1;
    #i := 0;
    WHILE #i < $PEND_CAP DO
        BASE @slot[#i];
        IF @slot[#i].state = 2 THEN
            {CUT}
            @slot[#i].state := 0;
        ELSIF @slot[#i].state = 1 THEN
            {CANCEL}
            @slot[#i].state := 0;
        END_IF;
        #i := #i + 1;
    END_WHILE;
    #ri := @read_index;
    WHILE #ri <> #Accepted DO
        #j := UDINT_TO_DINT(#ri MOD $RING_CAP);
        BASE @ring[#j];
        {RING_CANCEL}
        #ri := #ri + 1;
        @read_index := #ri;
    END_WHILE;
END_IF;
(* 3. close every blow whose duration has elapsed *)
#i := 0;
WHILE #i < $PEND_CAP DO
    BASE @slot[#i];
    IF @slot[#i].state = 2 THEN
        IF #NowUs - @slot[#i].on_us >= @slot[#i].duration_us THEN
            {CLOSE}
            @slot[#i].state := 0;
        END_IF;
    END_IF;
    #i := #i + 1;
END_WHILE;
(* 4. take accepted entries into free pending slots, in ring order; none while tripped *)
#ri := @read_index;
#waiting := #Accepted - #ri;
IF NOT #Tripped THEN
    WHILE #waiting > 0 DO
        #n := -1;
        #i := 0;
        WHILE #i < $PEND_CAP DO
            BASE @slot[#i];
            IF @slot[#i].state = 0 THEN
                #n := #i;
                EXIT;
            END_IF;
            #i := #i + 1;
        END_WHILE;
        IF #n < 0 THEN
            @overflow := @overflow + 1;
            #status := #status OR $S_PENDING_FULL;
            EXIT;
        END_IF;
        BASE @slot[#n];
        #j := UDINT_TO_DINT(#ri MOD $RING_CAP);
        BASE @ring[#j];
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
            CALL Log(Seq := #ri - 1, Lane := #lane, Flags := $F_INVALID, Mask := #mask, FirePulse := #pulse, OnPulse := #Encoder, OffPulse := #Encoder, DurUs := 0);
        ELSE
            @slot[#n].flags := 16#0;
            IF #dur > #MaxDurationUs THEN
                #dur := #MaxDurationUs;
                @slot[#n].flags := $F_CLAMPED;
                @clamped := @clamped + 1;
            END_IF;
            @slot[#n].state := 1;
            @slot[#n].seq := #seq;
            @slot[#n].lane := #lane;
            @slot[#n].fire_pulse := #pulse;
            @slot[#n].port_mask := #mask;
            @slot[#n].duration_us := #dur;
        END_IF;
    END_WHILE;
END_IF;
(* 5. open every due entry (d = fire pulse - encoder, signed 32-bit); skip it when late *)
#i := 0;
WHILE #i < $PEND_CAP DO
    BASE @slot[#i];
    IF @slot[#i].state = 1 THEN
        #d := UDINT_TO_DINT(DINT_TO_UDINT(@slot[#i].fire_pulse) - DINT_TO_UDINT(#Encoder));
        IF #d <= 0 THEN
            IF #d < -#LateTolPulses THEN
                @late := @late + 1;
                {LATE}
                @slot[#i].state := 0;
            ELSE
                @executed := @executed + 1;
                @slot[#i].state := 2;
                @slot[#i].on_pulse := #Encoder;
                @slot[#i].on_us := #NowUs;
            END_IF;
        END_IF;
    END_IF;
    #i := #i + 1;
END_WHILE;
(* 6. outputs: each lane's valves = OR of its blowing entries *)
#i := 0;
WHILE #i < $LANES DO
    #Valves[#i] := 16#0;
    #i := #i + 1;
END_WHILE;
#n := 0;
#j := 0;
#i := 0;
WHILE #i < $PEND_CAP DO
    BASE @slot[#i];
    IF @slot[#i].state <> 0 THEN
        #n := #n + 1;
    END_IF;
    IF @slot[#i].state = 2 THEN
        #j := #j + 1;
        #k := UINT_TO_DINT(@slot[#i].lane);
        #Valves[#k] := #Valves[#k] OR @slot[#i].port_mask;
    END_IF;
    #i := #i + 1;
END_WHILE;
#i := 0;
WHILE #i < $LANES DO
    @valves[#i] := #Valves[#i];
    #i := #i + 1;
END_WHILE;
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
    ("Started", "BOOL", "first scan of this instance done"),
    ("LastHb", "UDINT", "host heartbeat last seen"),
    ("HbUs", "UDINT", "clock when it last changed"),
    ("Accepted", "UDINT", "highest write_index accepted"),
    ("LastWi", "UDINT", "write_index seen at the last scan"),
]
FB_TEMPS = [
    ("i", "DINT"), ("j", "DINT"), ("k", "DINT"), ("n", "DINT"), ("d", "DINT"),
    ("ri", "UDINT"), ("wi", "UDINT"), ("t", "UDINT"), ("waiting", "UDINT"), ("hb", "UDINT"), ("seq", "UDINT"),
    ("dur", "UDINT"),
    ("pulse", "DINT"), ("mask", "DWORD"), ("lane", "UINT"), ("status", "WORD"), ("bad", "BOOL"),
]
LOG_INPUTS = [
    ("Seq", "UDINT"), ("Lane", "UINT"), ("Flags", "WORD"), ("Mask", "DWORD"),
    ("FirePulse", "DINT"), ("OnPulse", "DINT"), ("OffPulse", "DINT"), ("DurUs", "UDINT"),
]
