"""Phase 5, scoring: the field's grasp metrics (simulation displacement, penetration
depth, intersection volume, contact ratio, diversity) of any set of grasps, generated
or captured."""
