"""The plant FMU: find it (`plant.fmu_path`, or the bundled source FMU hil/fmu/), build its binary
from its sources when it has none for this platform (`fmpy.build.build_platform_binary`: cmake and a
C compiler, ~1 s, once: the result is cached outside the repo), check that it has the variables the
HIL drives, and load it with fmpy's `FMU2Slave`.

Cache: `$FLEXSORT_CACHE_DIR`, else `$XDG_CACHE_HOME/flexsort`, else `~/.cache/flexsort`; under it
`fmu/<model>-<hash of the FMU's files>/`, so an edited source builds anew. A bad path, a file that is
no FMU, or a missing variable is a `ConfigError` naming plant.fmu_path; a failed build or instantiation a `Failure` (exit 1; no cmake: a `UsageError`).
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import fmpy
from fmpy import read_model_description
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                       fmi2CallbackLoggerTYPE, fmi2CoSimulation)
from fmpy.logging import addLoggerProxy
from fmpy.model_description import ModelDescription

from foundation.errors import Failure, UsageError
from foundation.errors import ConfigError
from foundation.config import Config

BUNDLED = Path(__file__).resolve().parent / "fmu"
KEY = "plant.fmu_path"
INPUTS = ("Fx", "Fz")  # N, along x (from the discharge edge) and z (up)
PARAMETERS = ("mass", "drag_factor", "g", "x0", "z0", "vx0", "vz0")  # kg, kg/m, m/s², m, m, m/s, m/s
OUTPUTS = ("x", "z", "vx", "vz")  # m, m, m/s, m/s
OPTIONAL = ("max_step",)  # s: the FMU's largest internal step (a parameter)
CAUSALITY = {**{n: "input" for n in INPUTS}, **{n: "parameter" for n in PARAMETERS + OPTIONAL},
             **{n: "output" for n in OUTPUTS}}
VARIABLES_DOC = (f"inputs {', '.join(INPUTS)}; parameters {', '.join(PARAMETERS)} (optional {', '.join(OPTIONAL)}); "
                 f"outputs {', '.join(OUTPUTS)}, all Real")


def cache_root() -> Path:
    env = os.environ.get("FLEXSORT_CACHE_DIR")
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "flexsort"


@dataclass
class PlantFmu:
    """A loaded plant FMU: value references by name and a pool of instances of one library."""

    name: str  # what to call it in messages
    unzipdir: Path
    md: ModelDescription
    vr: dict[str, int]
    slave: FMU2Slave
    components: list = field(default_factory=list)  # instantiated fmi2Components
    messages: deque = field(default_factory=lambda: deque(maxlen=20))  # what the FMU logged, latest last
    callbacks: fmi2CallbackFunctions | None = None

    def __post_init__(self) -> None:
        # the FMU's log goes here, not to stdout (a --json run prints one object); fmpy's proxy
        # formats the variadic message
        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(self._log)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(fmpy.calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(fmpy.free)
        addLoggerProxy(ctypes.byref(cb))
        self.callbacks = cb

    def _log(self, env: object, instance: bytes, status: int, category: bytes, message: bytes) -> None:
        self.messages.append(message.decode("utf-8", "replace") if message else "")

    def failed(self, what: object) -> str:
        """A one-line account of a failed FMI call: the call and the FMU's last words."""
        last = f" The FMU says: {self.messages[-1]}" if self.messages else ""
        return f"{KEY}: {self.name}: {what}{last}"

    @property
    def once_per_process(self) -> bool:
        return bool(self.md.coSimulation.canBeInstantiatedOnlyOncePerProcess)

    def pool(self, k: int) -> list:
        """At least min(k, what the FMU allows) instances (one when it may be instantiated only once)."""
        k = 1 if self.once_per_process else max(k, 1)
        while len(self.components) < k:
            if not self.components:
                self.slave.instantiate(callbacks=self.callbacks)
                self.components.append(self.slave.component)
                continue
            c = self.slave.fmi2Instantiate(f"{self.slave.instanceName}{len(self.components)}".encode(),
                                           fmi2CoSimulation, self.md.guid.encode(),
                                           (self.unzipdir / "resources").as_uri().encode(),
                                           ctypes.byref(self.slave.callbacks), 0, 0)
            if c is None:
                if self.components:
                    break  # as many as it gives
                raise Failure(self.failed("fmi2Instantiate failed"))
            self.components.append(c)
        return self.components


_loaded: dict[tuple, PlantFmu] = {}


def load(cfg: Config) -> PlantFmu:
    """The plant FMU of `cfg` (built and loaded once per process and FMU content)."""
    given = cfg.plant.fmu_path
    src = BUNDLED if given is None else Path(given).expanduser()
    name = "the bundled FMU hil/fmu" if given is None else str(given)
    if not src.exists():
        raise ConfigError(f"{KEY}: {given}: no such file or folder")
    if src.is_file():
        if not zipfile.is_zipfile(src):
            raise ConfigError(f"{KEY}: {given}: not an FMU (an .fmu is a ZIP archive with modelDescription.xml)")
        digest = _digest([("", src.read_bytes())])
    else:
        if not (src / "modelDescription.xml").is_file():
            raise ConfigError(f"{KEY}: {given}: no modelDescription.xml in this folder (an FMU folder or .fmu file)")
        digest = _digest(_tree(src))
    key = (str(src.resolve()), digest)
    if key not in _loaded:
        _loaded[key] = _open(src, name, digest)
    return _loaded[key]


def _tree(folder: Path) -> list[tuple[str, bytes]]:
    """An FMU folder's files (not its binaries), for its hash."""
    return [(str(p.relative_to(folder)), p.read_bytes()) for p in sorted(folder.rglob("*"))
            if p.is_file() and p.relative_to(folder).parts[0] != "binaries" and "__pycache__" not in p.parts]


def _digest(files: list[tuple[str, bytes]]) -> str:
    h = hashlib.sha256(f"{fmpy.__version__} {fmpy.platform}".encode())
    for rel, data in files:
        h.update(rel.encode() + b"\0" + hashlib.sha256(data).digest())
    return h.hexdigest()[:16]


def _describe(unzipdir: Path, name: str) -> ModelDescription:
    try:
        md = read_model_description(unzipdir, validate=False)
    except Exception as e:  # noqa: BLE001 - fmpy raises plain Exceptions for a bad XML
        raise ConfigError(f"{KEY}: {name}: cannot read its modelDescription.xml: {str(e).splitlines()[0]}") from None
    if md.fmiVersion != "2.0":
        raise ConfigError(f"{KEY}: {name}: FMI {md.fmiVersion}, the plant needs FMI 2.0 co-simulation")
    if md.coSimulation is None:
        raise ConfigError(f"{KEY}: {name}: no CoSimulation interface, the plant needs FMI 2.0 co-simulation")
    by_name = {v.name: v for v in md.modelVariables}
    for var, causality in CAUSALITY.items():
        v = by_name.get(var)
        if v is None:
            if var in OPTIONAL:
                continue
            raise ConfigError(f"{KEY}: {name}: no variable {var!r} (a plant FMU needs {VARIABLES_DOC})")
        if v.type != "Real" or v.causality != causality:
            raise ConfigError(f"{KEY}: {name}: variable {var!r} is a {v.type} {v.causality}, must be a Real {causality}")
    return md


def _binary(unzipdir: Path, md: ModelDescription) -> Path:
    return unzipdir / "binaries" / fmpy.platform / (md.coSimulation.modelIdentifier + fmpy.sharedLibraryExtension)


def _open(src: Path, name: str, digest: str) -> PlantFmu:
    if src.is_file():
        unzipdir = _cached(src, digest, lambda d: fmpy.extract(src, d))
    else:
        unzipdir = src
    md = _describe(unzipdir, name)
    if not _binary(unzipdir, md).is_file():
        if not md.buildConfigurations:
            raise ConfigError(f"{KEY}: {name}: no binary for {fmpy.platform} and no sources to build one")
        extracted = unzipdir

        def copy_extracted_and_build(d: Path) -> None:
            shutil.copytree(extracted, d, dirs_exist_ok=True)
            _build(d, name)

        def copy_sources_and_build(d: Path) -> None:
            shutil.copytree(src, d, dirs_exist_ok=True, ignore=shutil.ignore_patterns("binaries", "__pycache__"))
            _build(d, name)

        if src.is_file():  # an extracted copy in the cache: build there
            unzipdir = _cached(src, digest + "-built", copy_extracted_and_build)
        else:
            unzipdir = _cached(src, digest, copy_sources_and_build)
    try:
        slave = FMU2Slave(guid=md.guid, unzipDirectory=str(unzipdir),
                          modelIdentifier=md.coSimulation.modelIdentifier, instanceName="piece")
    except Exception as e:  # noqa: BLE001 - fmpy raises plain Exceptions for a library it cannot load
        raise ConfigError(f"{KEY}: {name}: cannot load its binary: {str(e).splitlines()[0]}") from None
    vr = {v.name: v.valueReference for v in md.modelVariables if v.name in CAUSALITY}
    fmu = PlantFmu(name, unzipdir, md, vr, slave)
    try:
        fmu.pool(1)
    except Exception as e:  # noqa: BLE001
        raise ConfigError(fmu.failed(f"cannot instantiate it ({str(e).splitlines()[0]})")) from None
    return fmu


def _cached(src: Path, digest: str, make: Callable[[Path], None]) -> Path:
    """cache/fmu/<stem>-<digest>: made once by `make(folder)` in a scratch folder, then renamed into
    place (two processes building at once: the first rename wins, the other's copy is dropped)."""
    root = cache_root() / "fmu"
    final = root / f"{'bundled' if src == BUNDLED else src.stem}-{digest}"
    if final.is_dir():
        return final
    root.mkdir(parents=True, exist_ok=True)
    scratch = Path(tempfile.mkdtemp(prefix=".make-", dir=root))
    try:
        make(scratch)
        try:
            os.rename(scratch, final)
        except OSError:
            if not final.is_dir():
                raise
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    return final


def _build(unzipdir: Path, name: str) -> None:
    """build_platform_binary in a child process, its cmake output kept from our stdout (a --json
    run's output stays one object) and written to build.log next to the FMU."""
    what = f"plant.model = fmu: building {name} from its sources"
    if shutil.which("cmake") is None:
        raise UsageError(f"{what} needs cmake and a C and C++ compiler (cmake is not on PATH)")
    opts = {"CMAKE_SHARED_LINKER_FLAGS:STRING": "-Wl,--no-as-needed -lm"} if fmpy.system == "linux" else {}
    with tempfile.TemporaryDirectory() as build_dir:
        code = ("import sys; from fmpy.build import build_platform_binary as b; "
                f"b(sys.argv[1], build_dir=sys.argv[2], cmake_options={opts!r})")
        done = subprocess.run([sys.executable, "-c", code, str(unzipdir.resolve()), build_dir],
                              capture_output=True, text=True)
    log = unzipdir / "build.log"
    log.write_text(done.stdout + done.stderr, encoding="utf-8")
    if done.returncode != 0:
        keep = cache_root() / "fmu" / "last-failed-build.log"
        shutil.copyfile(log, keep)
        raise Failure(f"{what} failed: {_first_error(done.stderr + chr(10) + done.stdout)} (log: {keep})")


def _first_error(text: str) -> str:
    """The line of a cmake/compiler log that says what went wrong (a compiler error, else the first
    CMake Error with its indented detail)."""
    lines = text.splitlines()
    for ln in lines:
        if ": error:" in ln:
            return ln.strip()
    for i, ln in enumerate(lines):
        if ln.startswith("CMake Error"):
            detail = []
            for nxt in lines[i + 1:]:
                if nxt.strip() and not nxt.startswith("  "):
                    break
                detail.append(nxt.strip())
            return " ".join([ln.split(" (message)")[0].rstrip(":")] + [d for d in detail if d])
    rest = [ln.strip() for ln in lines if ln.strip()]
    return rest[-1] if rest else "no output"
