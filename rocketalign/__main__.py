from rocketalign.tools.cli import main

raise SystemExit(main())
