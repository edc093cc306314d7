"""The force-aware cascade of cVAEs (docs/method.md 8): encoder, cVAE, losses.

- :mod:`.encoder`: a PointNet++-style point-cloud encoder in plain torch;
- :mod:`.cvae`: :class:`~.cvae.ForceCVAE`, contact -> part -> force;
- :mod:`.losses`: reconstruction, part, force, KL (annealed) and stability losses.

Import the submodules (``from forcelabel.learning.model.cvae import ForceCVAE``); this
package itself imports nothing.
"""
