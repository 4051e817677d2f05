from esorl_cli import main

main()
