"""Training of the three MCM-LDM stages: ``vae`` (motion VAE), ``style`` (style extractor), ``ldm`` (denoiser).

- :mod:`.windows`: fixed-length windows of normalised features, balanced sampling and pairing through the labels
- :mod:`.stages`: each stage's batches, loss and validation figures
- :mod:`.loop`: the shared loop (progress bar, validation, best weights, checkpoints, resume, logs, run.json)
- :mod:`.commands`: the ``mcm-ldm train`` sub-command

This package imports torch only in :mod:`.loop` and :mod:`.stages`, so the CLI stays light.
"""


class TrainingError(Exception):
    """A one-line error the user can fix (no data set, missing weights, nothing to resume, config mismatch)."""
