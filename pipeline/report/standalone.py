"""A run folder that stands alone wherever it is copied: its report.md shows its figures
(relative links), and the explanations it cites travel with it: the sections of
REPRODUCTION.md it links to and of docs/method.md it names (both shipped inside the package)
are written beside it as ``explanations.md``."""

from __future__ import annotations

import re
from pathlib import Path

from pipeline.report.text import anchor

FILE = "explanations.md"  #: beside report.md
LINK = re.compile(re.escape(FILE) + r"#([\w\-]+)")
METHOD = re.compile(r"docs/method\.md, '([^']+)'")  #: a section of the method, by name
NOT_FOUND = "Cited but not found in this version's documents: "
HEADING = re.compile(r"^(#{1,6}) (.+)$")


def source(name: str = "REPRODUCTION.md") -> Path:
    """A shipped document (``REPRODUCTION.md``, ``method.md``): the checkout's, else the copy
    inside the installed package."""
    here = Path(__file__).resolve()
    checkout = here.parents[2] / ("docs/method.md" if name == "method.md" else name)
    return checkout if checkout.is_file() else here.parents[1] / "docs" / name


def sections(text: str) -> dict[str, str]:
    """Every section of a Markdown text by its heading's anchor: from the heading to the
    next heading of the same or a higher level."""
    lines = text.splitlines()
    heads = [(i, len(m.group(1)), m.group(2)) for i, line in enumerate(lines)
             if (m := HEADING.match(line))]
    out = {}
    for k, (i, level, title) in enumerate(heads):
        end = next((j for j, lv, _ in heads[k + 1:] if lv <= level), len(lines))
        out[anchor(title)] = "\n".join(lines[i:end]).rstrip()
    return out


def complete(report_dir: Path) -> None:
    """Append the folder's figures to its report.md and write its explanations.md."""
    report = report_dir / "report.md"
    figures = sorted(p.name for p in report_dir.glob("fig_*.png"))
    if figures:
        report.write_text(report.read_text().rstrip("\n") + "\n\n## Figures\n\n" + "\n\n".join(
            f"![{name}]({name})" for name in figures) + "\n")
    write(report_dir)


def write(report_dir: Path) -> Path | None:
    """``explanations.md`` in ``report_dir`` with the sections its report.md cites (None and
    no file if it cites none); a citation of no section is listed at its end."""
    text = (report_dir / "report.md").read_text()
    cited = [("REPRODUCTION.md", a) for a in dict.fromkeys(LINK.findall(text))]
    cited += [("method.md", anchor(t)) for t in dict.fromkeys(METHOD.findall(text))]
    if not cited:
        return None
    found = {name: sections(source(name).read_text()) for name in {n for n, _ in cited}}
    missing = [f"{n} #{a}" for n, a in cited if a not in found[n]]
    body = "\n\n".join(re.sub(r"^#+ ", "## ", found[n][a], count=1) for n, a in cited
                       if a in found[n])
    if missing:  # a citation the documents lost: said, never a failed run
        body += "\n\n" + NOT_FOUND + ", ".join(missing) + "\n"
    target = report_dir / FILE
    target.write_text("# Explanations cited by report.md\n\nThe sections of the project's "
                      "REPRODUCTION.md and docs/method.md that the report cites, as of this "
                      "version.\n\n" + body + "\n")
    return target
