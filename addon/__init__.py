"""MCM-LDM for Blender: the extension package, and the only code in this repository that imports bpy.

The panel, operators, preferences and headless batch command arrive with the Blender issue; until then the
extension registers nothing, so enabling it is harmless.
"""


def register() -> None:
    """Blender calls this when the extension is enabled."""


def unregister() -> None:
    """Blender calls this when the extension is disabled."""
