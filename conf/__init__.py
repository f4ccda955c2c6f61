"""bevpr's Hydra configs. Installed as the package ``bevpr.conf`` (``pkg://bevpr.conf``); see docs/configuration.md."""
