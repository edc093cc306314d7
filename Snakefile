# forcelabel: label hand-object grasps with contact forces by physics simulation.
#
#   snakemake -j2            label the dataset of config.yaml (the demo by default)
#   snakemake -j2 train      ... and train the force-aware cVAE on its labels
#   snakemake -j2 optimise   ... and generate grasps for the held-out objects, scored
#                            beside the dataset's own (every run scores those: results/metrics/)
#   snakemake -n             show what would run
#
# The stages, one include each, in pipeline order; input functions in common.smk.

import re

from snakemake.exceptions import WorkflowError
from snakemake.utils import min_version

from forcelabel.config import ConfigError, load_settings

min_version("9.0")


# the defaults beside this Snakefile; --configfile and --config override them
configfile: f"{workflow.basedir}/config.yaml"


# validated once, here, against workflow/schemas/config.schema.yaml, every default
# filled in: the rules and common.smk read SETTINGS (read-only); a bad key or value
# stops here in one line naming it (and the nearest valid key)
try:
    SETTINGS = load_settings(config)
except ConfigError as err:
    raise WorkflowError(f"invalid config: {err}") from None


include: "workflow/rules/common.smk"


wildcard_constraints:
    sample=r"[A-Za-z0-9_.][A-Za-z0-9_.-]*",
    key=r"[A-Za-z0-9-]+",
    shard=r"\d{5}",
    method="|".join(re.escape(m) for m in OPTIMISE_METHOD_FOLDERS),



include: "workflow/rules/00_dataset.smk"
include: "workflow/rules/01_decompose.smk"
include: "workflow/rules/02_scene.smk"
include: "workflow/rules/03_sweep.smk"
include: "workflow/rules/04_label.smk"
include: "workflow/rules/05_shard.smk"
include: "workflow/rules/06_report.smk"
include: "workflow/rules/07_points.smk"
include: "workflow/rules/08_train.smk"
include: "workflow/rules/09_grasp_metrics.smk"
include: "workflow/rules/10_optimise.smk"


# On a cluster the rules of forcelabel.resources.LOCAL run where Snakemake runs, not as
# jobs: each takes a second or two (10^5 samples: seconds), less than a SLURM job's own
# start (docs/scaling.md). This is the call the `localrules:` directive makes.
workflow.localrules(*job_requests.LOCAL)


rule all:
    input:
        f"{RESULTS}/summary.md",
        f"{RESULTS}/report/index.html",
    default_target: True


onsuccess:
    summary = Path(f"{RESULTS}/summary.md")
    if summary.exists():
        print(summary.read_text())
