//! The Comedi DAQ backend of selfsense (work in progress).
