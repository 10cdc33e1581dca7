"""Alarms (calibrations, alarm state, append-only journal, rule state), webhooks
(subscriptions, transactional outbox), and the adapters a feeder is configured with.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-13
"""

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("feeders") as batch:
        batch.add_column(sa.Column("adapters", sa.JSON, nullable=True))
    op.create_table(
        "calibrations",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("feeder_id", sa.Integer, sa.ForeignKey("feeders.id", ondelete="CASCADE"),
                  nullable=False),
        sa.Column("k", sa.Float, nullable=False),
        sa.Column("spread", sa.Float, nullable=False),
        sa.Column("samples", sa.Integer, nullable=False),
        sa.Column("start_us", sa.BigInteger, nullable=False),
        sa.Column("end_us", sa.BigInteger, nullable=False),
        sa.Column("accepted_by", sa.String(200), nullable=False),
        sa.Column("created_us", sa.BigInteger, nullable=False),
    )
    op.create_index("ix_calibrations_feeder", "calibrations", ["feeder_id", "created_us"])
    op.create_table(
        "alarms",
        sa.Column("feeder_id", sa.Integer, sa.ForeignKey("feeders.id", ondelete="CASCADE"),
                  nullable=False),
        sa.Column("rule", sa.String(60), nullable=False),
        sa.Column("state", sa.String(40), nullable=False),
        sa.Column("active", sa.Boolean, nullable=False),
        sa.Column("priority", sa.String(20), nullable=False),
        sa.Column("value", sa.Float, nullable=True),
        sa.Column("limit_value", sa.Float, nullable=True),
        sa.Column("message", sa.Text, nullable=False),
        sa.Column("changed_us", sa.BigInteger, nullable=False),
        sa.Column("activated_us", sa.BigInteger, nullable=True),
        sa.Column("acked_us", sa.BigInteger, nullable=True),
        sa.Column("shelved_until_us", sa.BigInteger, nullable=True),
        sa.Column("shelved_by", sa.String(200), nullable=True),
        sa.Column("shelve_reason", sa.Text, nullable=True),
        sa.Column("out_of_service", sa.Boolean, nullable=False),
        sa.Column("activations", sa.Text, nullable=False),
        sa.PrimaryKeyConstraint("feeder_id", "rule", name="pk_alarms"),
    )
    op.create_table(
        "alarm_journal",
        sa.Column("id", sa.BigInteger().with_variant(sa.Integer, "sqlite"), primary_key=True),
        sa.Column("feeder_id", sa.Integer, nullable=False),
        sa.Column("rule", sa.String(60), nullable=False),
        sa.Column("event", sa.String(40), nullable=False),
        sa.Column("state", sa.String(40), nullable=False),
        sa.Column("priority", sa.String(20), nullable=False),
        sa.Column("value", sa.Float, nullable=True),
        sa.Column("limit_value", sa.Float, nullable=True),
        sa.Column("actor", sa.String(200), nullable=False),
        sa.Column("message", sa.Text, nullable=False),
        sa.Column("event_us", sa.BigInteger, nullable=False),
        sa.Column("recorded_us", sa.BigInteger, nullable=False),
    )
    op.create_index("ix_journal_time", "alarm_journal", ["event_us"])
    op.create_index("ix_journal_feeder", "alarm_journal", ["feeder_id", "rule", "event_us"])
    op.create_table(
        "rule_state",
        sa.Column("feeder_id", sa.Integer, sa.ForeignKey("feeders.id", ondelete="CASCADE"),
                  primary_key=True),
        sa.Column("state", sa.JSON, nullable=False),
        sa.Column("updated_us", sa.BigInteger, nullable=False),
    )
    op.create_table(
        "webhook_subscriptions",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("url", sa.Text, nullable=False),
        sa.Column("secret", sa.Text, nullable=False),
        sa.Column("format", sa.String(20), nullable=False),
        sa.Column("filters", sa.JSON, nullable=False),
        sa.Column("enabled", sa.Boolean, nullable=False),
        sa.Column("disabled_reason", sa.Text, nullable=True),
        sa.Column("created_us", sa.BigInteger, nullable=False),
    )
    op.create_table(
        "outbox",
        sa.Column("id", sa.BigInteger().with_variant(sa.Integer, "sqlite"), primary_key=True),
        sa.Column("subscription_id", sa.Integer,
                  sa.ForeignKey("webhook_subscriptions.id", ondelete="CASCADE"), nullable=False),
        sa.Column("message_id", sa.String(64), nullable=False, unique=True),
        sa.Column("ordering_key", sa.String(120), nullable=False),
        sa.Column("body", sa.Text, nullable=False),
        sa.Column("status", sa.String(20), nullable=False),
        sa.Column("attempts", sa.Integer, nullable=False),
        sa.Column("next_attempt_us", sa.BigInteger, nullable=False),
        sa.Column("created_us", sa.BigInteger, nullable=False),
        sa.Column("delivered_us", sa.BigInteger, nullable=True),
        sa.Column("last_status", sa.Integer, nullable=True),
        sa.Column("last_error", sa.Text, nullable=True),
    )
    op.create_index("ix_outbox_due", "outbox", ["status", "next_attempt_us"])
    op.create_index("ix_outbox_order", "outbox", ["subscription_id", "ordering_key", "id"])
    op.create_table(
        "delivery_attempts",
        sa.Column("id", sa.BigInteger().with_variant(sa.Integer, "sqlite"), primary_key=True),
        sa.Column("outbox_id", sa.BigInteger, sa.ForeignKey("outbox.id", ondelete="CASCADE"),
                  nullable=False),
        sa.Column("attempt", sa.Integer, nullable=False),
        sa.Column("sent_us", sa.BigInteger, nullable=False),
        sa.Column("duration_ms", sa.Float, nullable=False),
        sa.Column("status_code", sa.Integer, nullable=True),
        sa.Column("error", sa.Text, nullable=True),
    )
    op.create_index("ix_attempts_outbox", "delivery_attempts", ["outbox_id", "attempt"])


def downgrade() -> None:
    op.drop_table("delivery_attempts")
    op.drop_index("ix_outbox_order", table_name="outbox")
    op.drop_index("ix_outbox_due", table_name="outbox")
    op.drop_table("outbox")
    op.drop_table("webhook_subscriptions")
    op.drop_table("rule_state")
    op.drop_index("ix_journal_feeder", table_name="alarm_journal")
    op.drop_index("ix_journal_time", table_name="alarm_journal")
    op.drop_table("alarm_journal")
    op.drop_table("alarms")
    op.drop_index("ix_calibrations_feeder", table_name="calibrations")
    op.drop_table("calibrations")
    with op.batch_alter_table("feeders") as batch:
        batch.drop_column("adapters")
