"""Stage 9, grasp metrics (rules ``grasp_metrics`` and ``grasp_metrics_summary``,
``forcelabel grasp-metrics``): the field's metrics (simulation displacement,
penetration depth, intersection volume, contact ratio, diversity) of any set of
grasps, generated or captured (docs/metrics.md)."""
