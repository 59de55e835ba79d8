"""Tools over finished datasets: the validator, Rerun inspection, the reference-trainer export."""
