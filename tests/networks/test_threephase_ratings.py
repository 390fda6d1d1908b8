"""Per-conductor current ratings of three-phase feeders, read from their sources."""

from __future__ import annotations

import math

import networks
from networks.library import create_net
from networks.threephase.library import OPENDSS_DATA
from networks.threephase.opendss import compile_file, from_opendss


def test_opendss_normamps_where_the_file_sets_them(tmp_path):
    text = ("clear\nnew circuit.t basekv=12.47 bus1=src\n"
            "new linecode.rated nphases=3 r1=0.1 x1=0.3 units=km normamps=250\n"
            "new line.coded bus1=src bus2=a linecode=rated length=1 units=km\n"
            "new line.own bus1=a bus2=b length=1 units=km r1=0.1 x1=0.3\n"
            "~ normamps=123.5 emergamps=200\n"
            "new line.plain bus1=b bus2=c length=1 units=km r1=0.1 x1=0.3\n"
            "new load.l bus1=c kv=12.47 kw=100 kvar=20\n"
            "set voltagebases=[12.47]\ncalcv\n")
    path = tmp_path / "rated.dss"
    path.write_text(text)
    feeder = from_opendss(path)
    rating = {e.name.lower(): e.i_max_a for e in feeder.branches}
    dss = compile_file(path)  # the source's own values (exact)
    for name in ("coded", "own"):
        dss.Lines.Name(name)
        assert rating[f"line.{name}"] == dss.Lines.NormAmps()
    assert rating["line.coded"] == 250.0 and rating["line.own"] == 123.5
    # OpenDSS's default normamps (400 A) is not the file's rating
    dss.Lines.Name("plain")
    assert dss.Lines.NormAmps() == 400.0 and math.isinf(rating["line.plain"])


def test_ieee_files_set_no_ratings():
    feeder = from_opendss(OPENDSS_DATA / "ieee13" / "IEEE13Nodeckt.dss")
    assert all(math.isinf(e.i_max_a) for e in feeder.branches)


def test_pandapower_max_i_ka():
    net = create_net("ieee-european-lv")
    feeder = networks.load("ieee-european-lv-3ph")
    rating = {e.name: e.i_max_a for e in feeder.branches if e.kind == "line"}
    assert len(rating) == len(net.line)
    for index, line in net.line.iterrows():  # exact: A = kA * 1000 * parallel
        assert rating[f"line {index}"] == line["max_i_ka"] * 1e3 * line["parallel"]
    trafos = [e for e in feeder.branches if e.kind == "transformer"]
    assert trafos and all(math.isinf(e.i_max_a) for e in trafos)
