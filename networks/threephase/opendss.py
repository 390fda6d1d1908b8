"""``from_opendss(path)``: an OpenDSS circuit as a three-phase feeder
(:class:`~networks.threephase.feeder.ThreePhaseFeeder`).

OpenDSSDirect.py (the ``opendssdirect.py`` package, which bundles the DSS C-API engine) parses
the file and its redirects; the reader then takes each element's *data* from it and builds the
element's primitive itself (:mod:`networks.threephase.primitives`):

- **Lines and switches**: the phase impedance and capacitance matrices OpenDSS holds for the
  line (``Lines.RMatrix``, ``XMatrix``, ``CMatrix`` per unit length, times ``Length``). These
  are Kron-reduced to the phase conductors: a line defined by geometry with a neutral wire, or
  by sequence impedances, has its grounded neutral folded in by OpenDSS's own reduction; the
  neutral's voltage and current are not represented. A line open at one end is left out.
- **Transformers** (two windings, wye or delta each, one or three phases) and **voltage
  regulators** (a transformer with a ``RegControl``): winding ``kV``, ``kVA``, ``%r``,
  ``XHL``, ``%imag``, ``%noloadloss`` and the tap of each winding. The taps of regulators are
  fixed: by default at those OpenDSS settles on in its snapshot solution of the file with its
  controls (``taps="settled"``), or as written in the file (``taps="file"``).
- **Capacitors**: ``kvar`` and ``kV`` (their steps' states as in the file, no CapControl).
- **Loads**: per phase, wye or delta, ``kW``/``kvar`` split evenly over the phases, the load
  model (1 constant power and 5 constant current, both with OpenDSS's constant-impedance
  fallback outside ``[Vminpu, Vmaxpu]``, matched at the edge; 2 constant impedance, 3 and 7
  constant P with quadratic Q, 4 CVR
  exponents, 5 constant current, 6 constant power, 8 ZIP shares) and the daily load shape.
- **The source** (``Vsource``): its Thevenin admittance (the ``YPrim`` block of its series
  impedance, which OpenDSS derives from ``MVAsc3``/``MVAsc1`` or ``Z1``/``Z0``) and its ideal
  voltages ``pu * basekV`` at ``angle``.
- Voltage bases: each bus's ``kVBase`` after the file's ``Set VoltageBases`` (required).

Any other element in service (generators, PV systems, storage, reactors, faults, three-winding
transformers, ...) is an :class:`~networks.errors.InputError` naming the element and the file
and line that define it; so is a file OpenDSS cannot parse (its message with file and line), a
missing redirect, a meshed circuit and an isolated phase (:mod:`networks.threephase.validate`).
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from networks.errors import InputError
from networks.threephase.feeder import Element, PhaseLoads, ThreePhaseFeeder
from networks.threephase.primitives import (
    CoreLosses,
    Winding,
    capacitor_yprim,
    line_yprim,
    transformer_yprim,
)
from networks.threephase.validate import check_topology

SUPPORTED = {"vsource", "line", "transformer", "capacitor", "load", "regcontrol"}
"""Element classes the reader takes (meters and monitors are not circuit elements)."""

_MODEL_POLYNOMIAL = {
    1: ((0, 0, 1), (0, 0, 1)),
    2: ((1, 0, 0), (1, 0, 0)),
    3: ((0, 0, 1), (1, 0, 0)),
    5: ((0, 1, 0), (0, 1, 0)),
    6: ((0, 0, 1), (0, 0, 1)),
    7: ((0, 0, 1), (1, 0, 0)),
}
"""OpenDSS load model -> ZIP shares (Z, I, P) of P and of Q."""


def engine():
    """The OpenDSSDirect module, or an :class:`InputError` saying how to install it."""
    try:
        import opendssdirect as dss  # lazy: the OpenDSS engine starts only to read a .dss
    except ImportError as exc:  # pragma: no cover - a dependency of the project
        raise InputError("reading OpenDSS files needs the opendssdirect.py package "
                         "(pip install opendssdirect.py)") from exc
    return dss


def compile_file(path: str | os.PathLike) -> object:
    """Compile ``path`` into OpenDSS's active circuit (cleared first); the engine module.

    Raises
    ------
    InputError
        Missing file, parse error, missing redirect (OpenDSS's message, which names the file
        and line), or a file that defines no circuit.
    """
    dss = engine()
    path = Path(path)
    if not path.is_file():
        raise InputError(f"OpenDSS file {str(path)!r} does not exist")
    cwd = os.getcwd()  # OpenDSS's compile changes the working directory: restore it
    try:
        dss.Text.Command("clear")
        dss.Text.Command(f"compile [{path.resolve()}]")
    except Exception as exc:  # DSSException carries OpenDSS's own message
        raise InputError(f"OpenDSS cannot read {str(path)!r}: {exc}") from exc
    finally:
        os.chdir(cwd)
    if dss.Circuit.NumBuses() == 0 and not dss.Circuit.AllElementNames():
        raise InputError(f"OpenDSS file {str(path)!r} defines no circuit")
    return dss


def defining_line(path: str | os.PathLike, element: str) -> str:
    """``"file:line"`` where ``element`` (``"Class.name"``) is defined in ``path`` or a file it
    redirects to; the file alone when not found."""
    cls, _, name = element.partition(".")
    pattern = re.compile(rf"^\s*new\s+(object\s*=\s*)?{re.escape(cls)}\.{re.escape(name)}\b",
                         re.IGNORECASE)
    redirect = re.compile(r"^\s*(redirect|compile)\s+\(?\[?\"?([^\s\"\])]+)", re.IGNORECASE)
    seen: set[Path] = set()
    stack = [Path(path).resolve()]
    while stack:
        current = stack.pop()
        if current in seen or not current.is_file():
            continue
        seen.add(current)
        with open(current, encoding="utf-8", errors="replace") as handle:
            for number, text in enumerate(handle, start=1):
                if pattern.search(text):
                    return f"{current}:{number}"
                match = redirect.match(text)
                if match:
                    stack.append((current.parent / match.group(2)).resolve())
    return str(path)


@dataclass(frozen=True)
class _Reader:
    """What every stage of :func:`from_opendss` reads with: the engine (its circuit compiled),
    the master file, and each ``(bus, phase)``'s node index."""

    dss: object
    path: Path
    lookup: dict
    f_hz: float

    def at(self, element: str) -> str:
        return defining_line(self.path, element)

    def conductor_nodes(self) -> tuple[np.ndarray, np.ndarray]:
        """The active element's node per conductor (-1: ground) and OpenDSS's node order."""
        dss = self.dss
        buses = dss.CktElement.BusNames()
        order = np.asarray(dss.CktElement.NodeOrder(), dtype=int)
        n_cond = dss.CktElement.NumConductors()
        nodes = np.full(order.size, -1)
        for c, node in enumerate(order):
            if node != 0:
                bus = buses[c // n_cond].split(".", 1)[0].lower()
                nodes[c] = self.lookup[(bus, int(node))]
        return nodes, order


@dataclass
class _Built:
    """What the element stage collects."""

    elements: list = field(default_factory=list)
    taps: dict = field(default_factory=dict)
    source: tuple | None = None
    notes: list = field(default_factory=list)


def from_opendss(path: str | os.PathLike, name: str | None = None, *, taps: str = "settled",
                 base_mva: float | None = None) -> ThreePhaseFeeder:
    """Read an OpenDSS circuit as a three-phase feeder (see the module docstring).

    Parameters
    ----------
    path:
        The circuit's master ``.dss`` file (``compile`` semantics: redirects relative to it).
    name:
        Feeder name; default the circuit's name.
    taps:
        ``"settled"`` (default): regulators fixed at the taps of OpenDSS's snapshot solution
        with its controls; ``"file"``: at the taps the file writes.
    base_mva:
        Power base of the per-unit residuals; default the power of ten nearest the total load.

    Raises
    ------
    InputError
        See the module docstring.
    """
    if taps not in ("settled", "file"):
        raise InputError(f"taps: expected 'settled' or 'file', got {taps!r}")
    path = Path(path)
    dss = compile_file(path)
    elements = dss.Circuit.AllElementNames()
    _check_supported(dss, path, elements)
    regulated = _regulated(dss)
    _settle(dss, str(path), taps)
    bus_phases, v_base_kv = _nodes(dss, str(path))
    reader = _Reader(dss, path, {bp: k for k, bp in enumerate(bus_phases)},
                     float(dss.Solution.Frequency()))
    built = _Built(notes=["lines: OpenDSS's Kron-reduced phase matrices (grounded neutrals "
                          "folded in)"])
    for element in elements:
        _element(reader, element, regulated, built)
    if built.source is None:  # pragma: no cover - checked above
        raise InputError(f"{path}: no enabled Vsource")
    loads, shapes = _loads(reader)
    total = float(np.hypot(loads.p_mw.sum(), loads.q_mvar.sum()))
    base = base_mva or (10.0 ** round(math.log10(total)) if total > 0 else 1.0)
    bus, nodes, e_v, y_s = built.source
    feeder = ThreePhaseFeeder(
        name=name or dss.Circuit.Name(), bus_phases=tuple(bus_phases), v_base_kv=v_base_kv,
        source_bus=bus, source_nodes=np.asarray(nodes), e_source_v=e_v, y_source_s=y_s,
        elements=tuple(built.elements), loads=loads, base_mva=base, f_hz=reader.f_hz,
        source_file=str(path), load_shapes=shapes, taps=built.taps, notes=tuple(built.notes))
    merged = check_topology(feeder, str(path))
    object.__setattr__(feeder, "notes", tuple(built.notes + merged))
    return feeder


def _check_supported(dss, path: Path, elements) -> None:
    """Every element in service is of a class the reader takes; exactly one Vsource."""
    for element in elements:
        cls = element.split(".", 1)[0].lower()
        if cls not in SUPPORTED:
            dss.Circuit.SetActiveElement(element)
            if dss.CktElement.Enabled():
                raise InputError(
                    f"{defining_line(path, element)}: element {element} is not supported by the "
                    f"three-phase reader (supported: {', '.join(sorted(SUPPORTED))})")
    sources = [e for e in elements if e.lower().startswith("vsource.")]
    if len(sources) != 1:
        raise InputError(f"{path}: expected exactly one Vsource, found {len(sources)}")


def _regulated(dss) -> dict[str, str]:
    """Transformer name (lower case) -> the RegControl that controls it."""
    regulated = {}
    for reg in dss.RegControls.AllNames() if dss.RegControls.Count() else []:
        dss.RegControls.Name(reg)
        regulated[dss.RegControls.Transformer().lower()] = reg
    return regulated


def _settle(dss, where: str, taps: str) -> None:
    """Settle the regulator taps by OpenDSS's snapshot solution (``taps="settled"``), or only
    build the bus list (``"file"``)."""
    if taps != "settled":
        dss.Text.Command("MakeBusList")
        return
    try:
        dss.Text.Command("set maxcontroliter=100")
        dss.Solution.Solve()
    except Exception as exc:
        raise InputError(f"{where}: OpenDSS's solution of the file failed: {exc}") from exc
    if not dss.Solution.Converged():
        raise InputError(f"{where}: OpenDSS's snapshot solution (to settle the regulator "
                         "taps) did not converge; pass taps='file'")


def _nodes(dss, where: str) -> tuple[list[tuple[str, int]], np.ndarray]:
    """The circuit's ``(bus, phase)`` nodes and their voltage bases, kV."""
    bus_phases = []
    for text in (n.lower() for n in dss.Circuit.AllNodeNames()):
        bus, _, phase = text.rpartition(".")
        bus_phases.append((bus, int(phase)))
    v_base_kv = np.empty(len(bus_phases))
    for k, (bus, _phase) in enumerate(bus_phases):
        dss.Circuit.SetActiveBus(bus)
        v_base_kv[k] = dss.Bus.kVBase()
    if not (v_base_kv > 0).all():
        missing = sorted({bus for (bus, _), v in zip(bus_phases, v_base_kv) if not v > 0})
        raise InputError(f"{where}: no voltage base at bus(es) {', '.join(missing[:8])}; the "
                         "file must set VoltageBases (and CalcVoltageBases)")
    return bus_phases, v_base_kv


def _element(reader: _Reader, element: str, regulated: dict, built: _Built) -> None:
    """Build one circuit element (source, line, transformer, capacitor) into ``built``."""
    dss = reader.dss
    cls, _, ename = element.partition(".")
    cls = cls.lower()
    dss.Circuit.SetActiveElement(element)
    if not dss.CktElement.Enabled() or cls in ("load", "regcontrol"):
        return
    buses = tuple(b.split(".", 1)[0].lower() for b in dss.CktElement.BusNames())
    nodes, order = reader.conductor_nodes()
    if cls == "vsource":
        built.source = _source(reader, element, buses, nodes)
        return
    is_open = [dss.CktElement.IsOpen(t + 1, 0) for t in range(dss.CktElement.NumTerminals())]
    if any(is_open):
        if len(buses) == 2 and not all(is_open):
            built.notes.append(f"{element} is open at one end and left out")
            return
        raise InputError(f"{reader.at(element)}: {element} is open")
    phases = np.where(nodes >= 0, order, 0)
    if cls == "line":
        built.elements.append(_line(reader, element, buses, nodes, phases))
    elif cls == "transformer":
        kind = "regulator" if ename.lower() in regulated else "transformer"
        made, taps = _transformer(reader, element, kind, (buses, nodes, phases))
        if kind == "regulator":
            built.taps[element] = taps
        built.elements.append(made)
    elif cls == "capacitor":
        built.elements.append(_capacitor(reader, element, buses, nodes, phases))


def _source(reader: _Reader, element: str, buses, nodes) -> tuple:
    """The Vsource: its bus, nodes, ideal voltages (V) and Thevenin admittance (S)."""
    dss = reader.dss
    y = _yprim(dss)
    n_phases = dss.CktElement.NumPhases()
    if n_phases != 3:
        raise InputError(f"{reader.at(element)}: the source must have 3 "
                         f"phases, {element} has {n_phases}")
    dss.Vsources.Name(element.partition(".")[2])
    v_ln = dss.Vsources.PU() * dss.Vsources.BasekV() * 1e3 / math.sqrt(3.0)
    angle = math.radians(dss.Vsources.AngleDeg())
    e_v = v_ln * np.exp(1j * (angle - 2 * math.pi / 3 * np.arange(3)))
    return buses[0], nodes[:3], e_v, y[:3, :3]


def _line(reader: _Reader, element: str, buses, nodes, phases) -> Element:
    """A line or switch from OpenDSS's Kron-reduced phase matrices."""
    dss = reader.dss
    dss.Lines.Name(element.partition(".")[2])
    length = dss.Lines.Length()
    n = dss.Lines.Phases()
    r = np.asarray(dss.Lines.RMatrix()).reshape(n, n)
    x = np.asarray(dss.Lines.XMatrix()).reshape(n, n)
    c_nf = np.asarray(dss.Lines.CMatrix()).reshape(n, n)
    z = (r + 1j * x) * length
    y_sh = 1j * 2 * math.pi * reader.f_hz * c_nf * 1e-9 * length
    kind = "switch" if dss.Lines.IsSwitch() else "line"
    code = dss.Lines.LineCode()
    rating = dss.Lines.NormAmps()
    explicit = _sets(reader.path, element, "normamps") or (
        bool(code) and _sets(reader.path, f"LineCode.{code}", "normamps"))
    return Element(element, kind, buses, nodes, phases, line_yprim(z, y_sh),
                   z_ohm=z, y_shunt_s=y_sh,
                   i_max_a=float(rating) if explicit and rating > 0 else math.inf)


def _sets(path: Path, element: str, prop: str) -> bool:
    """Whether the definition of ``element`` (its ``New`` line and the ``~`` lines after it)
    sets ``prop``: OpenDSS gives every line a ``normamps`` (400 A by default), a rating only
    where the file writes one."""
    where = defining_line(path, element)
    file, _, number = where.rpartition(":")
    if not number.isdigit():
        return False
    pattern = re.compile(rf"\b{re.escape(prop)}\s*=", re.IGNORECASE)
    with open(file, encoding="utf-8", errors="replace") as handle:
        lines = handle.read().splitlines()[int(number) - 1:]
    for k, text in enumerate(lines):
        if k and not text.lstrip().startswith("~"):
            return False
        if pattern.search(text.split("!", 1)[0]):
            return True
    return False


def _transformer(reader: _Reader, element: str, kind: str,
                 where: tuple) -> tuple[Element, tuple[float, ...]]:
    """A two-winding transformer or regulator (``where``: its buses, nodes and phases) and
    its windings' taps."""
    dss = reader.dss
    buses, nodes, phases = where
    dss.Transformers.Name(element.partition(".")[2])
    if dss.Transformers.NumWindings() != 2:
        raise InputError(
            f"{reader.at(element)}: {element} has {dss.Transformers.NumWindings()} windings; "
            "only two-winding transformers are supported")
    windings, kva = [], []
    for w in (1, 2):
        dss.Transformers.Wdg(w)
        conn = "delta" if dss.Transformers.IsDelta() else "wye"
        windings.append(Winding(conn, dss.Transformers.kV(), dss.Transformers.Tap(),
                                dss.Transformers.R()))
        kva.append(dss.Transformers.kVA())
        if conn == "wye" and dss.Transformers.Rneut() > 0:
            raise InputError(f"{reader.at(element)}: {element} winding {w} "
                             "has a neutral impedance (Rneut), which is not supported")
    core = CoreLosses(imag_pct=_property(dss, element, "%imag"),
                      noloadloss_pct=_property(dss, element, "%noloadloss"),
                      ppm_antifloat=_property(dss, element, "ppm_antifloat"))
    n_phases = dss.CktElement.NumPhases()
    y = transformer_yprim(n_phases, (windings[0], windings[1]), kva[0], dss.Transformers.Xhl(),
                          core)
    n_cond = dss.CktElement.NumConductors()
    if n_cond != n_phases + 1:
        raise InputError(f"{reader.at(element)}: {element}: unexpected "
                         f"conductor count {n_cond}")
    return (Element(element, kind, buses, nodes, phases, y),
            tuple(winding.tap for winding in windings))


def _capacitor(reader: _Reader, element: str, buses, nodes, phases) -> Element:
    """A shunt capacitor bank, its steps' states as in the file."""
    dss = reader.dss
    n_phases = dss.CktElement.NumPhases()
    dss.Capacitors.Name(element.partition(".")[2])
    states = np.asarray(dss.Capacitors.States(), dtype=float)
    kvar = dss.Capacitors.kvar() * (states.mean() if states.size else 1.0)
    conn = "delta" if dss.Capacitors.IsDelta() else "wye"
    y = capacitor_yprim(n_phases, kvar, dss.Capacitors.kV(), conn)
    return Element(element, "capacitor", buses[:1] if buses[1] == buses[0]
                   or not buses[1] else buses, nodes, phases, y)


def _yprim(dss) -> np.ndarray:
    y = np.asarray(dss.CktElement.YPrim(), dtype=float)
    y = y[0::2] + 1j * y[1::2]
    n = int(round(math.sqrt(y.size)))
    return y.reshape(n, n)


def _property(dss, element: str, prop: str) -> float:
    dss.Text.Command(f"? {element}.{prop}")
    try:
        return float(dss.Text.Result())
    except ValueError:
        return 0.0


def _loads(reader: _Reader) -> tuple[PhaseLoads, dict]:
    """The load entries per phase and the daily load shapes they use."""
    dss = reader.dss
    rows: dict[str, list] = {key: [] for key in (
        "names", "a", "b", "p", "q", "vb", "cp", "ep", "cq", "eq", "vmin", "vmax", "zout",
        "shape")}
    shapes: dict[str, tuple[np.ndarray, float]] = {}
    if not dss.Loads.Count():
        return PhaseLoads.empty(), shapes
    for lname in dss.Loads.AllNames():
        dss.Loads.Name(lname)
        element = f"Load.{lname}"
        dss.Circuit.SetActiveElement(element)
        if dss.CktElement.Enabled():
            _load_rows(reader, element, rows, shapes)
    as_f = lambda key: np.asarray(rows[key], dtype=float)  # noqa: E731
    loads = PhaseLoads(
        names=tuple(rows["names"]), node_a=np.asarray(rows["a"], dtype=int),
        node_b=np.asarray(rows["b"], dtype=int), p_mw=as_f("p"), q_mvar=as_f("q"),
        v_base_kv=as_f("vb"), coef_p=as_f("cp").reshape(-1, 3), exp_p=as_f("ep").reshape(-1, 3),
        coef_q=as_f("cq").reshape(-1, 3), exp_q=as_f("eq").reshape(-1, 3),
        v_min_pu=as_f("vmin"), v_max_pu=as_f("vmax"),
        z_outside=np.asarray(rows["zout"], dtype=bool), shape=tuple(rows["shape"]))
    return loads, shapes


def _load_rows(reader: _Reader, element: str, rows: dict, shapes: dict) -> None:
    """The active load's entries (one per phase, or phase pair for delta) into ``rows``; its
    daily shape into ``shapes``."""
    dss = reader.dss
    n = dss.Loads.Phases()
    model = int(dss.Loads.Model())
    bus = dss.CktElement.BusNames()[0].split(".", 1)[0].lower()
    cp, ep, cq, eq = _load_model(reader, element, model)
    p_mw, q_mvar = dss.Loads.kW() / 1e3 / n, dss.Loads.kvar() / 1e3 / n
    v_range = dss.Loads.Vminpu(), dss.Loads.Vmaxpu()
    terminals, vb = _load_terminals(list(dss.CktElement.NodeOrder()), n,
                                    bool(dss.Loads.IsDelta()), dss.Loads.kV())
    daily = _load_shape(reader, dss.Loads.Daily() or None, shapes)
    for node_a, node_b in terminals:
        rows["names"].append(element)
        rows["a"].append(reader.lookup[(bus, int(node_a))])
        rows["b"].append(reader.lookup[(bus, int(node_b))] if node_b else -1)
        rows["p"].append(p_mw)
        rows["q"].append(q_mvar)
        rows["vb"].append(vb)
        rows["cp"].append(cp)
        rows["ep"].append(ep)
        rows["cq"].append(cq)
        rows["eq"].append(eq)
        rows["vmin"].append(v_range[0])
        rows["vmax"].append(v_range[1])
        rows["zout"].append(model in (1, 5, 6))
        rows["shape"].append(daily)


def _load_model(reader: _Reader, element: str, model: int) -> tuple:
    """The active load's ZIP shares and exponents of P and of Q for OpenDSS's ``model``."""
    dss = reader.dss
    exp = (2.0, 1.0, 0.0)
    if model in _MODEL_POLYNOMIAL:
        cp, cq = _MODEL_POLYNOMIAL[model]
        return cp, exp, cq, exp
    if model == 4:
        return (1, 0, 0), (dss.Loads.CVRwatts(), 1.0, 0.0), (1, 0, 0), \
            (dss.Loads.CVRvars(), 1.0, 0.0)
    if model == 8:
        zipv = list(dss.Loads.ZipV())
        return tuple(zipv[0:3]), exp, tuple(zipv[3:6]), exp
    raise InputError(f"{reader.at(element)}: {element} has load model "
                     f"{model}, which is not supported")


def _load_terminals(order: list, n: int, delta: bool, kv: float) -> tuple[list, float]:
    """The ``(node, node)`` pairs (phase numbers, 0 ground) of a load's entries and their
    voltage base, kV."""
    if delta and n == 3:
        return [(order[k], order[(k + 1) % 3]) for k in range(3)], kv
    if delta:
        return ([(order[0], order[1])] if n == 1 else [(order[k], order[k + 1])
                                                        for k in range(n)]), kv
    neutral = order[n] if len(order) > n else 0
    return [(order[k], neutral) for k in range(n)], kv / math.sqrt(3.0) if n > 1 else kv


def _load_shape(reader: _Reader, daily: str | None, shapes: dict) -> str | None:
    """The daily load shape's name (lower case), read into ``shapes`` the first time."""
    if not daily:
        return None
    if daily.lower() not in shapes:
        dss = reader.dss
        dss.LoadShape.Name(daily)
        interval = dss.LoadShape.HrInterval()
        if interval <= 0:
            raise InputError(f"{reader.at('LoadShape.' + daily)}: load shape "
                             f"{daily} has no fixed interval, which is not supported")
        shapes[daily.lower()] = (np.asarray(dss.LoadShape.PMult(), dtype=float), interval)
    return daily.lower()
