"""Datasets in the 72-D slot contract, in layers that import downward only.

    contract/  the contract as code: slot space, View Registry, robot mappings, units, sidecar files,
               norm-stats format, dataset files, the integrity manifest, config problems, atomic writes, errors
    sources/   readers of raw inputs (video and PNG frames, LeRobot datasets, ROS bags, TFRecord/RLDS)
    check/     checking a dataset: validation against the whole contract, the streamed exact masked
               statistics (the writer computes its stats and gates an --overwrite through it)
    write/     converting: slot placement and masks, the LeRobot writer, the one conversion loop
    train/     training data: mixtures, sampler, normalization, the loader (never imports write/)
    tools/     Rerun inspection, the reference-trainer export, migrations
"""
