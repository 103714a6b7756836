import sys

from pb4u.study import main

sys.exit(main())
