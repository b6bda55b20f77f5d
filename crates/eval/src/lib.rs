//! The canonical evaluator and audits (see docs/eval-schema.md for the result schemas).
