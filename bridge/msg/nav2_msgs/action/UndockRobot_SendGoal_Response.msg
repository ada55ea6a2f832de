bool accepted
builtin_interfaces/Time stamp
