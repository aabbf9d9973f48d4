"""MCAP file tools: ``softtwin info`` (what is in a recording) and ``softtwin recover``
(a finalized, indexed copy of a truncated or ``.active`` recording).

The cores are pure functions (:func:`softtwin.tools.info.inspect_recording`,
:func:`softtwin.tools.recover.recover`); each module also offers ``add_arguments(parser)``
and ``run(args) -> int`` for the command line. Shared helpers (opening a file,
listing the files of a split session, a record scanner that survives truncation and
corruption) live in :mod:`softtwin.tools.mcap_files`.
"""
