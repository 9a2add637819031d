from bevmod_cli.main import main

main()
