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
from pathlib import Path

import numpy as np

from networks.errors import InputError
from networks.threephase.feeder import Element, PhaseLoads, ThreePhaseFeeder
from networks.threephase.primitives import capacitor_yprim, line_yprim, transformer_yprim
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
    where = str(path)
    elements = dss.Circuit.AllElementNames()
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
        raise InputError(f"{where}: expected exactly one Vsource, found {len(sources)}")
    notes = ["lines: OpenDSS's Kron-reduced phase matrices (grounded neutrals folded in)"]
    regulated = {}
    for reg in dss.RegControls.AllNames() if dss.RegControls.Count() else []:
        dss.RegControls.Name(reg)
        regulated[dss.RegControls.Transformer().lower()] = reg
    if taps == "settled":
        try:
            dss.Text.Command("set maxcontroliter=100")
            dss.Solution.Solve()
        except Exception as exc:
            raise InputError(f"{where}: OpenDSS's solution of the file failed: {exc}") from exc
        if not dss.Solution.Converged():
            raise InputError(f"{where}: OpenDSS's snapshot solution (to settle the regulator "
                             "taps) did not converge; pass taps='file'")
    else:
        dss.Text.Command("MakeBusList")
    node_names = [n.lower() for n in dss.Circuit.AllNodeNames()]
    bus_phases = []
    for text in node_names:
        bus, _, phase = text.rpartition(".")
        bus_phases.append((bus, int(phase)))
    lookup = {bp: k for k, bp in enumerate(bus_phases)}
    v_base_kv = np.empty(len(bus_phases))
    for k, (bus, _phase) in enumerate(bus_phases):
        dss.Circuit.SetActiveBus(bus)
        v_base_kv[k] = dss.Bus.kVBase()
    if not (v_base_kv > 0).all():
        missing = sorted({bus for (bus, _), v in zip(bus_phases, v_base_kv) if not v > 0})
        raise InputError(f"{where}: no voltage base at bus(es) {', '.join(missing[:8])}; the "
                         "file must set VoltageBases (and CalcVoltageBases)")
    f_hz = float(dss.Solution.Frequency())

    def conductor_nodes() -> tuple[np.ndarray, np.ndarray]:
        buses = dss.CktElement.BusNames()
        order = np.asarray(dss.CktElement.NodeOrder(), dtype=int)
        n_cond = dss.CktElement.NumConductors()
        nodes = np.full(order.size, -1)
        for c, node in enumerate(order):
            if node != 0:
                bus = buses[c // n_cond].split(".", 1)[0].lower()
                nodes[c] = lookup[(bus, int(node))]
        return nodes, order

    built: list[Element] = []
    fixed_taps: dict[str, tuple[float, ...]] = {}
    source = None
    for element in elements:
        cls, _, ename = element.partition(".")
        cls = cls.lower()
        dss.Circuit.SetActiveElement(element)
        if not dss.CktElement.Enabled() or cls in ("load", "regcontrol"):
            continue
        buses = tuple(b.split(".", 1)[0].lower() for b in dss.CktElement.BusNames())
        nodes, order = conductor_nodes()
        n_phases = dss.CktElement.NumPhases()
        n_cond = dss.CktElement.NumConductors()
        is_open = [dss.CktElement.IsOpen(t + 1, 0) for t in range(dss.CktElement.NumTerminals())]
        if cls == "vsource":
            y = _yprim(dss)
            if n_phases != 3:
                raise InputError(f"{defining_line(path, element)}: the source must have 3 "
                                 f"phases, {element} has {n_phases}")
            dss.Vsources.Name(ename)
            v_ln = dss.Vsources.PU() * dss.Vsources.BasekV() * 1e3 / math.sqrt(3.0)
            angle = math.radians(dss.Vsources.AngleDeg())
            e_v = v_ln * np.exp(1j * (angle - 2 * math.pi / 3 * np.arange(3)))
            source = (buses[0], nodes[:3], e_v, y[:3, :3])
            continue
        if any(is_open):
            if len(buses) == 2 and not all(is_open):
                notes.append(f"{element} is open at one end and left out")
                continue
            raise InputError(f"{defining_line(path, element)}: {element} is open")
        phases = np.where(nodes >= 0, order, 0)
        if cls == "line":
            dss.Lines.Name(ename)
            length = dss.Lines.Length()
            n = dss.Lines.Phases()
            r = np.asarray(dss.Lines.RMatrix()).reshape(n, n)
            x = np.asarray(dss.Lines.XMatrix()).reshape(n, n)
            c_nf = np.asarray(dss.Lines.CMatrix()).reshape(n, n)
            z = (r + 1j * x) * length
            y_sh = 1j * 2 * math.pi * f_hz * c_nf * 1e-9 * length
            kind = "switch" if dss.Lines.IsSwitch() else "line"
            built.append(Element(element, kind, buses, nodes, phases, line_yprim(z, y_sh),
                                 z_ohm=z, y_shunt_s=y_sh))
        elif cls == "transformer":
            dss.Transformers.Name(ename)
            if dss.Transformers.NumWindings() != 2:
                raise InputError(
                    f"{defining_line(path, element)}: {element} has "
                    f"{dss.Transformers.NumWindings()} windings; only two-winding transformers "
                    "are supported")
            conns, kv, kva, tap, r_pct = [], [], [], [], []
            for w in (1, 2):
                dss.Transformers.Wdg(w)
                conns.append("delta" if dss.Transformers.IsDelta() else "wye")
                kv.append(dss.Transformers.kV())
                kva.append(dss.Transformers.kVA())
                tap.append(dss.Transformers.Tap())
                r_pct.append(dss.Transformers.R())
                if conns[-1] == "wye" and dss.Transformers.Rneut() > 0:
                    raise InputError(f"{defining_line(path, element)}: {element} winding {w} "
                                     "has a neutral impedance (Rneut), which is not supported")
            y = transformer_yprim(
                n_phases, (conns[0], conns[1]), (kv[0], kv[1]), kva[0], (tap[0], tap[1]),
                (r_pct[0], r_pct[1]), dss.Transformers.Xhl(),
                imag_pct=_property(dss, element, "%imag"),
                noloadloss_pct=_property(dss, element, "%noloadloss"),
                ppm_antifloat=_property(dss, element, "ppm_antifloat"))
            if n_cond != n_phases + 1:
                raise InputError(f"{defining_line(path, element)}: {element}: unexpected "
                                 f"conductor count {n_cond}")
            kind = "regulator" if ename.lower() in regulated else "transformer"
            if kind == "regulator":
                fixed_taps[element] = tuple(tap)
            built.append(Element(element, kind, buses, nodes, phases, y))
        elif cls == "capacitor":
            dss.Capacitors.Name(ename)
            states = np.asarray(dss.Capacitors.States(), dtype=float)
            kvar = dss.Capacitors.kvar() * (states.mean() if states.size else 1.0)
            conn = "delta" if dss.Capacitors.IsDelta() else "wye"
            y = capacitor_yprim(n_phases, kvar, dss.Capacitors.kV(), conn)
            built.append(Element(element, "capacitor", buses[:1] if buses[1] == buses[0]
                                 or not buses[1] else buses, nodes, phases, y))
    if source is None:  # pragma: no cover - checked above
        raise InputError(f"{where}: no enabled Vsource")
    loads, shapes = _loads(dss, path, lookup, v_base_kv)
    total = float(np.hypot(loads.p_mw.sum(), loads.q_mvar.sum()))
    base = base_mva or (10.0 ** round(math.log10(total)) if total > 0 else 1.0)
    feeder = ThreePhaseFeeder(
        name=name or dss.Circuit.Name(), bus_phases=tuple(bus_phases), v_base_kv=v_base_kv,
        source_bus=source[0], source_nodes=np.asarray(source[1]), e_source_v=source[2],
        y_source_s=source[3], elements=tuple(built), loads=loads, base_mva=base, f_hz=f_hz,
        source_file=str(path), load_shapes=shapes, taps=fixed_taps, notes=tuple(notes))
    merged = check_topology(feeder, where)
    object.__setattr__(feeder, "notes", tuple(notes + merged))
    return feeder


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


def _loads(dss, path, lookup, v_base_kv) -> tuple[PhaseLoads, dict]:
    """The load entries per phase and the daily load shapes they use."""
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
        if not dss.CktElement.Enabled():
            continue
        n = dss.Loads.Phases()
        delta = bool(dss.Loads.IsDelta())
        model = int(dss.Loads.Model())
        bus = dss.CktElement.BusNames()[0].split(".", 1)[0].lower()
        order = list(dss.CktElement.NodeOrder())
        kv = dss.Loads.kV()
        p_mw = dss.Loads.kW() / 1e3 / n
        q_mvar = dss.Loads.kvar() / 1e3 / n
        exp = (2.0, 1.0, 0.0)
        if model in _MODEL_POLYNOMIAL:
            cp, cq = _MODEL_POLYNOMIAL[model]
            ep = eq = exp
        elif model == 4:
            cp, cq = (1, 0, 0), (1, 0, 0)
            ep, eq = (dss.Loads.CVRwatts(), 1.0, 0.0), (dss.Loads.CVRvars(), 1.0, 0.0)
        elif model == 8:
            zipv = list(dss.Loads.ZipV())
            cp, cq = tuple(zipv[0:3]), tuple(zipv[3:6])
            ep = eq = exp
        else:
            raise InputError(f"{defining_line(path, element)}: {element} has load model "
                             f"{model}, which is not supported")
        if delta and n == 3:
            terminals = [(order[k], order[(k + 1) % 3]) for k in range(3)]
            vb = kv
        elif delta:
            terminals = [(order[0], order[1])] if n == 1 else [(order[k], order[k + 1])
                                                               for k in range(n)]
            vb = kv
        else:
            neutral = order[n] if len(order) > n else 0
            terminals = [(order[k], neutral) for k in range(n)]
            vb = kv / math.sqrt(3.0) if n > 1 else kv
        daily = dss.Loads.Daily() or None
        if daily and daily.lower() not in shapes:
            dss.LoadShape.Name(daily)
            interval = dss.LoadShape.HrInterval()
            if interval <= 0:
                raise InputError(f"{defining_line(path, 'LoadShape.' + daily)}: load shape "
                                 f"{daily} has no fixed interval, which is not supported")
            shapes[daily.lower()] = (np.asarray(dss.LoadShape.PMult(), dtype=float), interval)
        for node_a, node_b in terminals:
            rows["names"].append(element)
            rows["a"].append(lookup[(bus, int(node_a))])
            rows["b"].append(lookup[(bus, int(node_b))] if node_b else -1)
            rows["p"].append(p_mw)
            rows["q"].append(q_mvar)
            rows["vb"].append(vb)
            rows["cp"].append(cp)
            rows["ep"].append(ep)
            rows["cq"].append(cq)
            rows["eq"].append(eq)
            rows["vmin"].append(dss.Loads.Vminpu())
            rows["vmax"].append(dss.Loads.Vmaxpu())
            rows["zout"].append(model in (1, 5, 6))
            rows["shape"].append(daily.lower() if daily else None)
    as_f = lambda key: np.asarray(rows[key], dtype=float)  # noqa: E731
    loads = PhaseLoads(
        names=tuple(rows["names"]), node_a=np.asarray(rows["a"], dtype=int),
        node_b=np.asarray(rows["b"], dtype=int), p_mw=as_f("p"), q_mvar=as_f("q"),
        v_base_kv=as_f("vb"), coef_p=as_f("cp").reshape(-1, 3), exp_p=as_f("ep").reshape(-1, 3),
        coef_q=as_f("cq").reshape(-1, 3), exp_q=as_f("eq").reshape(-1, 3),
        v_min_pu=as_f("vmin"), v_max_pu=as_f("vmax"),
        z_outside=np.asarray(rows["zout"], dtype=bool), shape=tuple(rows["shape"]))
    return loads, shapes
