"""Checking a converted dataset: `validate` (every rule of the contract; `meta`, `stats_rules`,
`video` hold the rule groups, `report` the collected violations) and `stats` (the streamed,
exact masked statistics that the writer writes and the validator recomputes)."""
