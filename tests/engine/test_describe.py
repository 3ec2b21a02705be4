"""``hfv-cosim describe`` against the FMUs' modelDescription, the README tables, and the FMUs'
documentation/index.html written by the build."""
import csv
import io
import re
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

from cosim.cli import main
from cosim.describe import markdown, variable_table

ROOT = Path(__file__).resolve().parents[2]
NAMES = ("HfvPlant", "GndscController", "VelocityPid")


def _xml(fmu):
    with zipfile.ZipFile(fmu) as z:
        return ET.fromstring(z.read("modelDescription.xml"))


def test_table_rows_are_the_model_description(fmu_dir):
    for name in NAMES:
        fmu = fmu_dir / f"{name}.fmu"
        model, cols, rows = variable_table(fmu)
        svs = _xml(fmu).findall("ModelVariables/ScalarVariable")
        assert model == name and len(rows) == len(svs)
        for row, sv in zip(rows, svs):
            d = dict(zip(cols, row))
            el = next(iter(sv))
            assert (d["name"], d["causality"], d["type"]) == (sv.get("name"), sv.get("causality"), el.tag)
            assert d["start"] == el.get("start", "") and d["description"] == sv.get("description", "")
            assert d["unit"] == el.get("unit", "") or el.get("declaredType")


def test_readme_tables_are_the_describe_output_of_fresh_fmus(fmu_dir):
    """The README's variable tables equal `hfv-cosim describe` on the FMUs built for this session."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    m = re.search(r"<!-- describe:begin -->\n(.*?)<!-- describe:end -->", text, re.S)
    assert m, "README lacks the describe:begin/end markers"
    fresh = markdown([fmu_dir / f"{n}.fmu" for n in NAMES])
    assert m.group(1).strip() == fresh.strip(), "README variable tables drifted: paste `hfv-cosim describe` output"


def test_cli_markdown_and_csv(capsys, fmu_dir):
    fmus = [str(fmu_dir / f"{n}.fmu") for n in NAMES]
    assert main(["describe", *fmus]) == 0
    out = capsys.readouterr().out
    assert out.count("#### ") == 3 and "| `delta_e` | input | Real | rad |" in out
    assert main(["describe", "--format", "csv", *fmus]) == 0
    rows = list(csv.DictReader(io.StringIO(capsys.readouterr().out)))
    total = sum(len(_xml(f).findall("ModelVariables/ScalarVariable")) for f in fmus)
    assert len(rows) == total
    pid = [r for r in rows if r["fmu"] == "VelocityPid.fmu" and r["name"] == "Kp"]
    assert pid and pid[0]["causality"] == "parameter" and pid[0]["start"] == "0.5"


def test_cli_missing_fmu_is_one_line_error(capsys, tmp_path):
    assert main(["describe", str(tmp_path / "None.fmu")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "None.fmu not found" in err[0]


def test_build_writes_documentation_page(fmu_dir):
    """Each FMU carries documentation/index.html: its description, every variable, its equations."""
    for name in NAMES:
        fmu = fmu_dir / f"{name}.fmu"
        with zipfile.ZipFile(fmu) as z:
            page = z.read("documentation/index.html").decode("utf-8")
        root = _xml(fmu)
        assert f"<h1>{name}</h1>" in page
        assert root.get("description").replace('"', "&quot;") in page
        for sv in root.iterfind("ModelVariables/ScalarVariable"):
            assert f"<td>{sv.get('name')}</td>" in page
        assert "<h2>Equations</h2>" in page
    plant = zipfile.ZipFile(fmu_dir / "HfvPlant.fmu").read("documentation/index.html").decode()
    assert "hdot     = V sin(gamma)" in plant  # eq. (2) as the plant maths states it
