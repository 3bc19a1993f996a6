"""The sections of the evaluation report and how they are written (Markdown, plots beside it, JSON numbers)."""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path


@dataclass(frozen=True)
class EvalSettings:
    """What every experiment shares: the seed of its scenes and how many trials it runs."""

    seed: int = 0                 # scene i of an experiment depends only on (seed, i)
    quick: bool = False           # a small run (CI smoke test, a first look): fewer objects and trials
    objects: tuple[str, ...] = () # extra objects: library names or user mesh files, added to each experiment's set
    workers: int = 0              # trial processes; 0 = experiments.parallel.default_workers() (2 cores: 2)


@dataclass
class Section:
    """One experiment's part of the report."""

    title: str
    markdown: str                                        # the text, tables included (GitHub Markdown)
    numbers: dict = field(default_factory=dict)          # what the README quotes, written to results.json
    figures: list[Path] = field(default_factory=list)    # plots in out_dir, linked from the markdown


def write_report(sections: list[Section], out_dir: Path, header: str) -> Path:
    """Write ``out_dir/report.md`` and ``out_dir/results.json``; returns the report's path."""
    out_dir.mkdir(parents=True, exist_ok=True)
    text = [header.rstrip(), ""]
    for s in sections:
        text += [f"## {s.title}", "", s.markdown.rstrip(), ""]
    report = out_dir / "report.md"
    report.write_text("\n".join(text))
    (out_dir / "results.json").write_text(json.dumps({s.title: s.numbers for s in sections}, indent=2, default=float))
    return report
