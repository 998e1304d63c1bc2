//! borelink deterministic discrete-event simulation of a whole drill string
