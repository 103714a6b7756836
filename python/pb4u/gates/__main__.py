import sys

from pb4u.gates import main

sys.exit(main())
