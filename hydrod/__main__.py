from hydrod.cli import main

raise SystemExit(main())
