from apfd.shell.cli import main

raise SystemExit(main())
