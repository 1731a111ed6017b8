"""What talks to a real cell: KUKA RSI (:mod:`.rsi`) and the log files of the file workflow (:mod:`.logs`)."""
