"""Phase 4, generation: hand poses fitted to the maps the model predicts for a new
object (keypoints from the force map, a rigid fit, then the optimisation)."""
