"""MCM-LDM's model side: options, motion representation, networks, the numpy DDIM sampler and the transfer pipeline
(modules of this package), with the subpackages :mod:`.runtime` (backends), :mod:`.commands` (the ``mcm-ldm``
command line), :mod:`.training`, :mod:`.evaluation` and :mod:`.onnx_tools` (export). It imports ``retarget``, never
the Blender add-on; inference needs only numpy and onnxruntime.
"""

# The first CPU-load reading of the process, taken as early as possible: by the time a backend plans its threads,
# the interval since then is long enough that it need not sleep to measure the load (see cpu_load).
from . import cpu_load  # noqa: F401
