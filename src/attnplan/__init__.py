"""attnplan: plan multi-robot missions so that a few human operators can oversee many robots."""

__version__ = "0.1.0"
