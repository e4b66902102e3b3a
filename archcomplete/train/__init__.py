"""The one training engine every model uses, and the per-model recipes."""
