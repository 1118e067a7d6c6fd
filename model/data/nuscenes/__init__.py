"""nuScenes in and out: a dataset in the devkit's on-disk layout becomes priorlens logs, one per
scene (:mod:`.importer`), our logs become such a dataset (:mod:`.exporter`), and the detection
benchmark's results files are read and written (:mod:`.results`). :mod:`.tables` reads the tables.
"""
