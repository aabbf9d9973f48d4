from softtwin.cli.main import main

raise SystemExit(main())
