"""The studies: the ETH/UCY leave-one-out runs and their tables, the controlled study on the
generated world, the variants compared, the validation choice, the pooled tails and their
bootstrap intervals, and the study's tables and plot."""
