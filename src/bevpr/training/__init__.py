"""Training: the LightningModule, batch-hard mining and losses."""
