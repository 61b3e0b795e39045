"""Training of the three MCM-LDM stages: ``vae`` (motion VAE), ``style`` (style extractor), ``ldm`` (denoiser).

- :mod:`.stages`: each stage's batches, loss and validation figures; :mod:`.distill`: the guidance-distilled student;
  :mod:`.eval_stages`: the evaluation networks (classifiers and baseline)
- :mod:`.tensors`: the helpers the stages share
- :mod:`.registry`: every stage by name (`build_stage`)
- :mod:`.loop`: the shared loop (progress bar, validation, best weights, checkpoints, resume, logs, run.json)

Their windows (fixed-length windows of normalised features, balanced sampling and pairing through the labels) are
:mod:`mcm_ldm_core.windows`, shared with the evaluation; the ``mcm-ldm train`` sub-command is
:mod:`mcm_ldm_core.commands.train`. This package imports torch in every module but this one, which the CLI imports
for `TrainingError`, so the CLI stays light.
"""


class TrainingError(Exception):
    """A one-line error the user can fix (no data set, missing weights, nothing to resume, config mismatch)."""
