"""Stage 5 (rule ``summary``, ``forcelabel summary``): the end of a run, what was
labelled, what failed and why, and where it all is (``summary.md``)."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pyarrow.dataset as ds

from forcelabel.files import remove_stale_temporaries, write_text_atomic
from forcelabel.labelling.shard import dampratio_at_top


def summarise(samples: dict[str, list], contacts_rows: int, labels_dir: str, report: str | None = None) -> str:
    """A Markdown summary of the samples table (as a dict of columns). It ends with
    what a person should look at: the flagged counts (:func:`flagged_line`) and the
    report's path (``report``, when given)."""
    status = samples["status"]
    n = len(status)
    labelled = [k for k, s in enumerate(status) if s == "labelled"]
    failed = [k for k, s in enumerate(status) if s != "labelled"]
    lines = ["# forcelabel run summary", ""]
    lines.append(f"- samples: {n}; labelled {len(labelled)}, failed {len(failed)}")
    if labelled:
        stable = sum(bool(samples["stable"][k]) for k in labelled)
        disp = np.array([samples["displacement_norm"][k] for k in labelled])
        lines.append(f"- stable: {stable} of {len(labelled)} labelled ({100.0 * stable / len(labelled):.1f} %)")
        lines.append(f"- median final displacement: {100.0 * float(np.median(disp)):.2f} cm")
        lines.append(f"- contact labels: {contacts_rows}")
        flagged = [k for k in labelled if samples.get("flagged", [None] * n)[k]]
        if flagged:
            kinds = Counter(f for k in flagged for f in samples["flags"][k])
            lines.append(
                f"- label-sanity flags: {len(flagged)} of {len(labelled)} labelled ("
                + ", ".join(f"{name} {count}" for name, count in sorted(kinds.items()))
                + "; thresholds: sanity in the config): "
                + ", ".join(samples["sample_id"][k] for k in flagged)
            )
        else:
            lines.append(f"- label-sanity flags: none of {len(labelled)} labelled")
        edge = [k for k in labelled if samples.get("dampratio_at_edge", [None] * n)[k]]
        if edge:
            top = sum(dampratio_at_top(True, samples["dampratio"][k], samples["fine_dampratios"][k]) for k in edge)
            lines.append(
                f"- damping ratio at the edge of the searched range: {len(edge)} of {len(labelled)} "
                f"({top} at the top, {len(edge) - top} at the bottom; their optimum may lie outside it)"
            )
    if failed:
        reasons = Counter((samples["failed_stage"][k], samples["failed_reason"][k]) for k in failed)
        lines.append("- failures by stage and reason:")
        for (stage, reason), count in sorted(reasons.items(), key=lambda kv: (-kv[1], kv[0])):
            lines.append(f"  - {count} x {stage}: {reason}")
        lines.append("- failed samples: " + ", ".join(samples["sample_id"][k] for k in failed))
        results = Path(labels_dir).parent
        lines.append(
            f"- after fixing a cause: `forcelabel retry --results {results}`, then run snakemake again "
            "exactly as this run was started (the same --configfile and --config): it retries them alone"
        )
    lines.append(f"- labels: {labels_dir}/samples/ and {labels_dir}/contacts/ (Parquet datasets)")
    lines.append(flagged_line(samples))
    if report is not None:
        lines.append(f"- report: {report} (open it in a browser)")
    return "\n".join(lines) + "\n"


def flagged_line(samples: dict[str, list]) -> str:
    """One line of what was flagged: labelled samples with no contacts, with the damping
    ratio at the top or bottom of the searched range, with label-sanity flags, and the
    failures by stage (samples table as a dict of columns)."""
    status = samples["status"]
    n = len(status)
    labelled = [k for k, s in enumerate(status) if s == "labelled"]
    failed = [k for k, s in enumerate(status) if s != "labelled"]
    none = [None] * n
    no_contacts = sum(int(samples.get("n_contacts", none)[k] or 0) == 0 for k in labelled)
    edge = [k for k in labelled if samples.get("dampratio_at_edge", none)[k]]
    top = sum(dampratio_at_top(True, samples["dampratio"][k], samples["fine_dampratios"][k]) for k in edge)
    sanity = sum(bool(samples.get("flagged", none)[k]) for k in labelled)
    by_stage = Counter(samples["failed_stage"][k] for k in failed)
    parts = [
        f"{no_contacts} labelled with no contacts",
        f"{top} with r at the top of the range, {len(edge) - top} at the bottom",
        f"{sanity} with label-sanity flags",
        f"{len(failed)} failed" + (" (" + ", ".join(f"{stage} {c}" for stage, c in sorted(by_stage.items())) + ")"
                                   if failed else ""),
    ]
    return "- flagged: " + "; ".join(parts)


def run_summary(samples_files, contacts_files, out, results=None, report=None) -> str:
    """Edge: summarise this run's shards into ``out``; return the text.

    Only the given shard files are read. A Parquet file in the labels folders that
    the run did not write (a leftover of a run with another ``shard.samples_per_
    shard``) would be read by anyone reading the folder as a dataset: the summary
    names it, to be removed. ``results``: the run's results folder, swept for the
    temporaries of writers that were killed (:func:`forcelabel.files.remove_stale_temporaries`).
    ``report``: the label report's page, named at the end.
    """
    if results is not None:
        remove_stale_temporaries(results)
    samples_files = [Path(p) for p in samples_files]
    contacts_files = [Path(p) for p in contacts_files]
    labels_dir = samples_files[0].parent.parent
    samples = ds.dataset(samples_files, format="parquet").to_table().to_pydict()
    contacts = ds.dataset(contacts_files, format="parquet").count_rows()
    text = summarise(samples, contacts, str(labels_dir), report=None if report is None else str(report))
    ours = {p.resolve() for p in samples_files + contacts_files}
    strays = sorted(
        str(p)
        for folder in {p.parent for p in samples_files + contacts_files}
        for p in folder.glob("*.parquet")
        if p.resolve() not in ours
    )
    if strays:  # before the closing lines (flagged counts, the report)
        lines = text.splitlines()
        tail = 2 if report is not None else 1
        lines.insert(len(lines) - tail, "- WARNING: files in the labels folders that this run did not write "
                     "(remove them): " + ", ".join(strays))
        text = "\n".join(lines) + "\n"
    write_text_atomic(out, text)
    return text
