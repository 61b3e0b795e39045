"""MCM-LDM Style Transfer: the Blender extension, and the only code in this repository that imports bpy.

A sidebar panel (3D Viewport, tab "Style Transfer"), the operators (``bpy.ops.mcm_ldm.transfer_style`` and the
mapping tools), live guidance, and the headless ``mcm_ldm`` command line (``blender -b FILE -c mcm_ldm batch``).
Inside Blender, ``mcm_ldm_core`` and ``retarget`` come from the wheel bundled with the extension. The modules are
imported on registration, so that importing the package itself needs no Blender.
"""


def register() -> None:
    """Blender calls this when the extension is enabled."""
    from . import batch, operators, panel, properties

    for module in (properties, operators, panel, batch):
        module.register()


def unregister() -> None:
    """Blender calls this when the extension is disabled."""
    from . import batch, engine, live, operators, panel, properties

    for module in (batch, panel, operators, properties):
        module.unregister()
    live.forget()
    engine.forget()
