# forcelabel: label hand-object grasps with contact forces by physics simulation.
#
#   snakemake -j2            label the dataset of config.yaml (the demo by default)
#   snakemake -j2 train      ... and train the force-aware cVAE on its labels
#   snakemake -j2 optimise   ... and generate grasps for the held-out objects, scored
#                            beside the dataset's own (every run scores those: results/metrics/)
#   snakemake -n             show what would run
#
# The stages, one include each, in pipeline order; input functions in common.smk.

from snakemake.utils import min_version, validate

min_version("9.0")


# the defaults beside this Snakefile; --configfile and --config override them
configfile: f"{workflow.basedir}/config.yaml"


validate(config, "workflow/schemas/config.schema.yaml")


include: "workflow/rules/common.smk"
include: "workflow/rules/00_dataset.smk"
include: "workflow/rules/01_decompose.smk"
include: "workflow/rules/02_mjcf.smk"
include: "workflow/rules/03_simulate.smk"
include: "workflow/rules/04_select.smk"
include: "workflow/rules/05_shard.smk"
include: "workflow/rules/06_report.smk"
include: "workflow/rules/07_points.smk"
include: "workflow/rules/08_train.smk"
include: "workflow/rules/09_grasp_metrics.smk"
include: "workflow/rules/10_optimise.smk"


rule all:
    input:
        f"{RESULTS}/summary.md",
        f"{RESULTS}/report/index.html",
    default_target: True


onsuccess:
    summary = Path(f"{RESULTS}/summary.md")
    if summary.exists():
        print(summary.read_text())
