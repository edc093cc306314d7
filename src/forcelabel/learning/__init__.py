"""Phase 3, learning: the force-aware model, trained on the labels.

- :mod:`~forcelabel.learning.points`: stage 7, per-point maps of every labelled sample
  (contact, part, force) on its object's surface;
- :mod:`~forcelabel.learning.dataset`: the points shards as a PyTorch ``Dataset``;
- :mod:`~forcelabel.learning.model`: the cascade of cVAEs and its losses;
- :mod:`~forcelabel.learning.train`: stage 8, training (resumable);
- :mod:`~forcelabel.learning.evaluate`: stage 8 too, the model on held-out objects,
  beside the average predictor;
- :mod:`~forcelabel.learning.predict`: maps drawn for a new object.
"""
