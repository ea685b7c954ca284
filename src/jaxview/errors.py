"""The library's exceptions: each is a ValueError whose message names the file,
the item and the field at fault, so a CLI can print it and exit 2."""


class SceneError(ValueError):
    """A scene file or scene value is malformed."""
