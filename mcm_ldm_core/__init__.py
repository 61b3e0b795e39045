"""MCM-LDM's model side: options, motion representation, networks, the numpy DDIM sampler and the transfer pipeline
(modules of this package), with the subpackages :mod:`.runtime` (backends), :mod:`.commands` (the ``mcm-ldm``
command line), :mod:`.training`, :mod:`.evaluation` and :mod:`.onnx_tools` (export). It imports ``retarget``, never
the Blender add-on; inference needs only numpy and onnxruntime.
"""
