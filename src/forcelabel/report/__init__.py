"""Stage 6, the label report (rule ``report``, ``forcelabel report``): the appendix's
figures (docs/method.md 6) drawn from the shards, and one HTML page of them
(docs/report.md).

:func:`run_report` reads a shard folder (``labels/samples/``, ``labels/contacts/``)
and writes into ``out_dir``:

- ``displacement_histogram.png``  Fig. 5: final displacements, the first bin's share
  and the free-fall distance marked;
- ``normal_force_density.png``    Fig. 3: the density of all labelled normal forces;
- ``part_forces.png``             Fig. 2: a violin of normal forces per hand part;
- ``gallery.png`` and ``gallery/<sample>.png``  Fig. 6: samples drawn with their
  contact forces and gravity, stable and unstable apart; ``gallery/<sample>.html``
  an interactive 3-D view of each (:mod:`forcelabel.report.interactive`);
- ``sweeps.png``                  the damping-ratio sweep of a few samples;
- ``failures.png``, ``failures.tsv``  failures by stage and reason, the failed ids;
- ``statistics.json``             every number the page prints;
- ``index.html``                  one self-contained page with all of it.

The modules: :mod:`~forcelabel.report.build` (the report's files, :func:`build_report`,
and writing them, :func:`run_report`), :mod:`~forcelabel.report.data` (the shards read,
the numbers defined), :mod:`~forcelabel.report.figures` (matplotlib's Agg backend:
no display, no GPU), :mod:`~forcelabel.report.gallery` (the samples' panels, drawn
from their scene folders), :mod:`~forcelabel.report.interactive` (the 3-D pages),
:mod:`~forcelabel.report.html` (the page). ``forcelabel view SAMPLE``
(:mod:`forcelabel.report.view`) opens a sample's scene in MuJoCo's viewer at its
label frame; the gallery's captions print that command.
"""

import importlib

#: What the package gives, and the module that defines it (imported on first use, so
#: that ``forcelabel``'s commands start without pyarrow.dataset and matplotlib).
_EXPORTS = {
    "FIGURES": "build",
    "build_report": "build",
    "run_report": "build",
    "ReportError": "data",
    "labels_from_tables": "data",
    "read_labels": "data",
}


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"forcelabel.report.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'forcelabel.report' has no attribute {name!r}")


__all__ = [
    "FIGURES",
    "ReportError",
    "build_report",
    "labels_from_tables",
    "read_labels",
    "run_report",
]
