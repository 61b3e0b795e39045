"""Evaluation of style transfer (``mcm-ldm eval``, docs/evaluation.md).

- :mod:`.config`: the evaluation networks' configuration (``configs/eval.toml``)
- :mod:`.networks`: the content/style classifiers and the 1D-conv + AdaIN baseline (torch)
- :mod:`.networks_io`: loading them for inference, packing them into ``models/eval/``
- :mod:`.metrics`: FMD, accuracy, TSI, FSF (and the foot-skate ratio of :mod:`mcm_ldm_core.footlock`)
- :mod:`.clips`, :mod:`.pairs`: the real clips (a built data set or the archives) and the evaluation pairs
- :mod:`.evaluator`: the rows and one run over the pairs; :mod:`.report`: bar, markdown, JSON, plot, preview

The ``eval`` sub-command is :mod:`mcm_ldm_core.commands.evaluate`. The classifiers and the baseline run with torch
(the ``train``/``test`` extras), like training.
"""
