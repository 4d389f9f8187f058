"""Pictures: plots of runs and reports, the condition contact sheet (preview)."""
