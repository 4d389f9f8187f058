"""Test-only worlds, importable from any test as ``helpers.<module>`` (pytest puts tests/ on
sys.path): small hand-made Mitsuba worlds (:mod:`.render_world`) and an exact ray-cast
stereo source (:mod:`.stereo_world`). They are not part of the installed package."""
