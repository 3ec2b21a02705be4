"""Variable tables of FMUs, read from their ``modelDescription.xml`` (``hfv-cosim describe``).

:func:`variable_table` gives the columns and rows of one FMU (name, causality, type, unit, start,
min and max where any variable declares them, description); :func:`markdown` and :func:`csv_text`
print them. The README's variable tables are this module's output.
"""
from __future__ import annotations

import csv
import io
import zipfile
from pathlib import Path
from typing import List, Sequence, Tuple
from xml.etree import ElementTree as ET

from cosim.errors import CosimError

TYPES = ("Real", "Integer", "Boolean", "String", "Enumeration")
#: columns always shown, and those shown when some variable of the FMU has them
BASE = ("name", "causality", "type", "unit", "start")
OPTIONAL = ("min", "max")


def read_model_description(fmu: Path | str) -> ET.Element:
    """The root element of an FMU's ``modelDescription.xml``."""
    fmu = Path(fmu)
    try:
        with zipfile.ZipFile(fmu) as z:
            text = z.read("modelDescription.xml")
    except FileNotFoundError:
        raise CosimError(f"FMU file {fmu} not found") from None
    except (zipfile.BadZipFile, KeyError):
        raise CosimError(f"FMU file {fmu} is corrupt (no modelDescription.xml in a zip archive)") from None
    try:
        return ET.fromstring(text)
    except ET.ParseError as e:
        raise CosimError(f"FMU file {fmu}: modelDescription.xml is not valid XML ({e})") from None


def variable_table(fmu: Path | str) -> Tuple[str, List[str], List[List[str]]]:
    """Model name, column names and one row of text per variable (in the file's order).

    Parameters
    ----------
    fmu : str or Path
        An FMU file.

    Returns
    -------
    model_name : str
    columns : list of str
        ``name, causality, type, unit, start``, then ``min`` and ``max`` when a variable declares
        them, then ``description``.
    rows : list of list of str
        The attributes as written in the model description ("" where absent; the unit of a
        declared type when the variable has none).
    """
    root = read_model_description(fmu)
    type_units = {}
    for t in root.iterfind("TypeDefinitions/SimpleType"):
        for child in t:
            if child.get("unit"):
                type_units[t.get("name")] = child.get("unit")
    raw = []
    if root.get("fmiVersion", "").startswith("3"):  # FMI 3.0: the element is the type, attributes on it
        pairs = [(el, el) for el in root.iterfind("ModelVariables/*")]
    else:
        pairs = [(sv, next((c for c in sv if c.tag in TYPES), None))
                 for sv in root.iterfind("ModelVariables/ScalarVariable")]
    for sv, el in pairs:
        attrs = dict(el.attrib) if el is not None else {}
        unit = attrs.get("unit") or type_units.get(attrs.get("declaredType"), "")
        raw.append({"name": sv.get("name", ""), "causality": sv.get("causality", "local"),
                    "type": el.tag if el is not None else "", "unit": unit, "start": attrs.get("start", ""),
                    "min": attrs.get("min", ""), "max": attrs.get("max", ""),
                    "description": sv.get("description", "")})
    columns = list(BASE) + [c for c in OPTIONAL if any(r[c] for r in raw)] + ["description"]
    return root.get("modelName", Path(fmu).stem), columns, [[r[c] for c in columns] for r in raw]


def _cell(text: str, code: bool) -> str:
    text = text.replace("|", r"\|")
    return f"`{text}`" if code and text else text


def markdown(fmus: Sequence[Path | str]) -> str:
    """One ``#### NAME.fmu`` section with a Markdown table per FMU."""
    parts = []
    for fmu in fmus:
        _, columns, rows = variable_table(fmu)
        lines = [f"#### {Path(fmu).name}", "", "| " + " | ".join(columns) + " |",
                 "|" + "---|" * len(columns)]
        lines += ["| " + " | ".join(_cell(v, c == "name") for v, c in zip(row, columns)) + " |" for row in rows]
        parts.append("\n".join(lines))
    return "\n\n".join(parts) + "\n"


def csv_text(fmus: Sequence[Path | str]) -> str:
    """One CSV of every variable of the FMUs, the FMU file name in the first column."""
    tables = [(Path(f).name, *variable_table(f)[1:]) for f in fmus]
    columns = ["fmu"] + list(BASE) + [c for c in OPTIONAL if any(c in t[1] for t in tables)] + ["description"]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for name, cols, rows in tables:
        for row in rows:
            d = dict(zip(cols, row), fmu=name)
            w.writerow([d.get(c, "") for c in columns])
    return buf.getvalue()
