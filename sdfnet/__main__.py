from sdfnet.cli import main

raise SystemExit(main())
