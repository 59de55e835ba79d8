"""Every console script of the toolkit; the only layer that composes converters, model and deploy."""
