// A helper with a deliberate error on line 3.
float helper() {
    return undeclared_thing;
}
