from lfcam.cli import main

raise SystemExit(main())
