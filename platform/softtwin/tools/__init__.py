"""MCAP file tools: ``softtwin info`` (what is in a recording) and ``softtwin recover``
(a finalized, indexed copy of a truncated or ``.active`` recording).

The cores are pure functions (:func:`softtwin.tools.info.inspect_recording`,
:func:`softtwin.tools.recover.recover`); each module also offers ``add_arguments(parser)``
and ``run(args) -> int`` for the command line. Shared helpers (opening a file,
listing the files of a split session, a record scanner that survives truncation and
corruption) are imported from :mod:`softtwin.tools.mcap_files`.

Each of those three modules is the import point of a few smaller ones: ``mcap_format``,
``sessions``, ``mcap_scan``, ``mcap_parse``, ``mcap_chunks``, ``mcap_summary`` (the shared
helpers); ``info_model``, ``info_readers``, ``info_stats``, ``info_format`` (info);
``recover_report``, ``recover_plan``, ``recover_writer`` (recover). Import from the three.

Registering the sub-commands (argument dests: info ``paths``, ``json``; recover
``files``, ``output``, ``quiet``)::

    from softtwin.tools import info, recover
    p = sub.add_parser("info", help="what is in a recording")
    info.add_arguments(p); p.set_defaults(func=info.run)
    p = sub.add_parser("recover", help="finalize a truncated or .active recording")
    recover.add_arguments(p); p.set_defaults(func=recover.run)
    ...
    return args.func(args)   # 0 on success, 2 on a RecordingError (one line on stderr)
"""
