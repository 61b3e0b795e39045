"""The ``mcm-ldm`` command line (``python -m mcm_ldm_core``): :mod:`.cli` is the argparse entry point (``main``,
and the small ``data build`` and ``preview`` sub-commands), each other module one job's sub-command.

- :mod:`.transfer`: ``transfer`` and ``demo``
- :mod:`.train`: ``train vae|style|ldm|distill|classifier|baseline``
- :mod:`.evaluate`: ``eval``
- :mod:`.export`: ``export model`` and ``export onnx``
- :mod:`.bench`: ``bench`` (with :mod:`.bench_peak`, the GEMM peak and the FLOP count it reports)
- :mod:`.errors`: `CommandError`, the one-line error every sub-command raises for the user

torch is imported only when a sub-command that needs it runs (training, export, evaluation, the torch backend).
"""
