"""The contract as code: what every dataset of the toolkit is, with no reader or writer behind it."""
