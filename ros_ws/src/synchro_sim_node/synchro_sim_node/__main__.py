from .simulation_node import main

raise SystemExit(main())
