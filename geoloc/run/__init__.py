"""The run infrastructure: the one run loop (:mod:`~geoloc.run.loop`), its executors (:mod:`~geoloc.run.parallel`),
the JSONL logs (:mod:`~geoloc.run.log`), the folder lock (:mod:`~geoloc.run.lock`), crash-safe writes
(:mod:`~geoloc.run.atomicio`), safe file names (:mod:`~geoloc.run.safepath`) and the record schemas checked on
read-back (:mod:`~geoloc.run.schemas`). It runs any pipeline's items and imports no domain package."""
