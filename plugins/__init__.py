"""trackd's built-in plugins, installed as ``trackd_plugins`` and registered through the
``trackd`` entry-point group exactly as a third-party plugin is."""
