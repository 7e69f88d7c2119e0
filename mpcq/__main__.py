from mpcq.cli import main

main()
