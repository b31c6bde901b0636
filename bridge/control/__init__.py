"""Control design and the law: design configs, tracking model, LMI synthesis and its
certificates, references, and the state-feedback tracking law. Pure math, no I/O."""
