"""NDT registration, map building and localization."""
