from agrinav.cli import main

raise SystemExit(main())
