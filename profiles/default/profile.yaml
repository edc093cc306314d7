# forcelabel's default Snakemake profile (read by snakemake on its own).
# Every stage writes its outputs beside their destination and renames them into
# place, so a job cut off by a kill is safe to rerun: do it without asking.
rerun-incomplete: true
