"""Sub-commands of ``jamjax`` (:mod:`protocols.cli` is the entry module and parses the arguments)."""
