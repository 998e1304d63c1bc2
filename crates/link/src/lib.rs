//! borelink tokio media: UDP broadcast to peers, serial, impairment wrapper
