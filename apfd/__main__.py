from apfd.cli import main

raise SystemExit(main())
