/* Input of scripts/gen-comedi-bindings.sh: everything selfsense-comedi-sys binds. */
#include <comedilib.h>
