"""scrpriors: scene coordinate regression with reconstruction priors."""

__version__ = "0.1.0"
