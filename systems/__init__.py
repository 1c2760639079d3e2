"""lawine's built-in systems, one module each.

They are registered in ``pyproject.toml`` under the ``lawine.systems``
entry-point group, exactly like third-party plugins; ``lawine systems`` lists
them with their stage and description.
"""
