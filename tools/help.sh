# Sourced by the tools/*.sh scripts before they do anything: called with -h or --help as its
# first argument, a script prints its header comment (what it does and its usage) and exits.
#   . "$(dirname "$0")/help.sh" "${1:-}"
case "${1:-}" in
  -h|--help) sed -n '2,/^[^#]/{/^#/{s/^# \{0,1\}//;p}}' "$0"; exit 0 ;;
esac
