"""Phase 4, generation: hand poses fitted to the maps the model predicts for a new
object (keypoints from the force map, a rigid fit, then the optimisation)."""

#: The generation methods, each object's grasps made by both (forcelabel.generation.optimise):
#: ``force_aware`` (keypoints from the force map) and ``baseline`` (the paper's: the
#: contact and part maps alone).
METHODS = ("force_aware", "baseline")


def sweep_folder(w_pene: float) -> str:
    """The folder, under the optimisation's, of the grasps optimised again at the
    penetration weight ``w_pene`` (``optimise.w_pene_sweep``): ``w_pene/<w>``."""
    return f"w_pene/{float(w_pene):g}"
