# forcelabel on a SLURM cluster (docs/scaling.md):
#
#   snakemake --profile profiles/slurm
#
# It needs snakemake-executor-plugin-slurm (pinned in environment.txt). Every rule
# asks for its own threads, memory (mem_mb) and time (runtime, minutes), from its
# measured benchmarks scaled by its work (config.yaml `resources:`); this file holds
# what belongs to a site. Copy it (e.g. to ~/.config/snakemake/forcelabel/) or edit
# it here, and fill in your site's settings:
executor: slurm
jobs: 100                  # SLURM jobs queued or running at once
latency-wait: 60           # seconds a job's outputs may take to appear on a shared file system
default-resources:
  # the partition and account your jobs are charged to: uncomment and fill in, e.g.
  # slurm_partition: "compute"
  # slurm_account: "my_group"
  # (unset: SLURM's default partition, and the account the plugin finds for you)
  tmpdir: system_tmpdir
# Without job accounting (no slurmdbd), squeue must answer the status queries:
# slurm-status-command: squeue
# The training job asks for resources.train_gpus GPUs (config.yaml; 0 by default):
# set it, and a partition with GPUs for that rule alone, e.g.
# set-resources:
#   train_model:
#     slurm_partition: "gpu"
